"""Geotags for photogrammetry: geotags.csv, OpenDroneMap's geo.txt, footprints GeoJSON.

A recording is written with the real MCAP recorder: a known trajectory north, telemetry
that wanders off it by a known sinusoid, attitude, and CAMERA_TRIGGER feedback at known
exposure instants. The files are read back with ``csv``, the way ODM reads geo.txt, and
with the ``geojson`` package, and every coordinate must be the telemetry at the exposure,
converted independently here with pymap3d.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
from pathlib import Path

import geojson
import msgspec
import numpy as np
import pymap3d
import pytest
from shapely.geometry import Point, shape

from onboard.analysis.flight import analyze_recording
from onboard.analysis.geotags import (
    CSV_COLUMNS,
    GeotagError,
    check_image_names,
    exposure_times,
    write_geotags,
)
from onboard.cameras import load_camera_library
from onboard.commands import analyze as analyze_command
from onboard.comms.messages import (
    AttitudeRecord,
    CameraFeedback,
    PlanPiece,
    PlanRecord,
    PositionVelocityNedRecord,
    SetpointRecord,
    TriggerRecord,
    ViewpointRecord,
    ViewpointsRecord,
)
from onboard.config import load_config
from onboard.planning.trajectory import PiecewiseThrustTrajectory
from onboard.record.writer import McapRecorder, mission_metadata

HOME = (47.397742, 8.545594, 488.0)
T0 = 1_760_000_000.0  # trajectory start, UNIX s
ALTITUDE = 10.0
CAMERA = "gopro-hero8-wide"
EXPOSURES_S = (0.05, 3.02, 5.98)  # trajectory time of each picture
WANDER_E = 0.3  # m: telemetry east offset amplitude


def _trajectory() -> PiecewiseThrustTrajectory:
    # North along x: 2 s at +2.5 m/s^2, 2 s cruise at 5 m/s, 2 s braking: 0 -> 10 -> 20 m.
    g = 9.81
    return PiecewiseThrustTrajectory(
        start_position=np.array([0.0, 0.0, -ALTITUDE]),
        start_velocity=np.zeros(3),
        dt=np.array([2.0, 1.0, 1.0, 2.0]),
        thrust=np.array([[2.5, 0, -g], [0, 0, -g], [0, 0, -g], [-2.5, 0, -g]]),
        waypoint_piece_index=(-1, 1, 3),
        gravity=np.array([0.0, 0.0, g]),
    )


def _telemetry(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 'measured' state: the plan plus a known eastward wander."""
    sample = _trajectory().sample(t - T0)
    position = sample.position.copy()
    velocity = sample.velocity.copy()
    position[:, 1] += WANDER_E * np.sin(t - T0)
    velocity[:, 1] += WANDER_E * np.cos(t - T0)
    return position, velocity


def _floats(values: np.ndarray) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in values)
    return x, y, z


def _yaw(t: np.ndarray) -> np.ndarray:
    return 170.0 + 4.0 * (t - T0)  # crosses +-180: interpolation must not spin


def _write_recording(directory: Path, *, feedback: str = "utc", triggers: bool = True) -> Path:
    traj = _trajectory()
    config = load_config()
    camera = load_camera_library()[CAMERA]
    request = {
        "name": "geotag test",
        "area_ned": [[0, -5], [20, -5], [20, 5], [0, 5]],
        "camera": CAMERA,
        "altitude_m": ALTITUDE,
    }
    metadata = mission_metadata(mission_id="geotags", request=request)
    metadata["config"] = {"json": msgspec.json.encode(config).decode()}
    recorder = McapRecorder(directory, "geotags", metadata, flush_interval_s=0.1)
    ns = lambda t: int(t * 1e9)  # noqa: E731
    recorder.write(
        "/survey/viewpoints",
        ViewpointsRecord(
            mission_id="geotags",
            viewpoints=[
                ViewpointRecord(index=i, position_ned=(10.0 * i, 0.0, -ALTITUDE), max_speed=6.0)
                for i in range(3)
            ],
            altitude_m=ALTITUDE,
            gsd_m=camera.gsd(ALTITUDE),
            camera=CAMERA,
            home_lat_deg=HOME[0],
            home_lon_deg=HOME[1],
            home_alt_m=HOME[2],
        ),
        ns(T0 - 5),
    )
    recorder.write(
        "/survey/plan",
        PlanRecord(
            mission_id="geotags",
            start_position=_floats(traj.start_position),
            start_velocity=(0.0, 0.0, 0.0),
            pieces=[
                PlanPiece(dt=float(d), thrust=_floats(u))
                for d, u in zip(traj.dt, traj.thrust, strict=True)
            ],
            waypoint_piece_index=list(traj.waypoint_piece_index),
            duration_s=traj.duration,
        ),
        ns(T0 - 4),
    )
    for t in np.arange(T0 - 2.0, T0 + 8.0, 0.1):
        position, velocity = _telemetry(np.array([t]))
        recorder.write(
            "/telemetry/position_velocity_ned",
            PositionVelocityNedRecord(
                time=float(t), position_ned=_floats(position[0]), velocity_ned=_floats(velocity[0])
            ),
            ns(t),
        )
        yaw = (float(_yaw(np.array([t]))[0]) + 180.0) % 360.0 - 180.0
        recorder.write(
            "/telemetry/attitude",
            AttitudeRecord(time=float(t), roll_deg=0.5, pitch_deg=-3.0, yaw_deg=yaw),
            ns(t),
        )
    for t in np.arange(0.0, traj.duration + 1e-9, 0.02):
        s = traj.sample(float(t))
        recorder.write(
            "/setpoint",
            SetpointRecord(
                t=float(t),
                position_ned=_floats(s.position),
                velocity_ned=_floats(s.velocity),
                acceleration_ned=(0.0, 0.0, 0.0),
                send_time=T0 + float(t),
                late_s=0.0,
            ),
            ns(T0 + t),
        )
    for i, te in enumerate(EXPOSURES_S):
        sent = T0 + te - 0.01
        if triggers:
            recorder.write(
                "/camera/trigger",
                TriggerRecord(
                    viewpoint=i, planned_time=te, actual_time=te, send_time=sent, speed=5.0
                ),
                ns(sent),
            )
        arrival = T0 + te + (0.03 if i != 1 else 0.09)
        if feedback == "utc":
            stamp = round((T0 + te) * 1e6)
        elif feedback == "boot":
            stamp = round((te + 1234.5) * 1e6)  # autopilot up for 20 minutes
        else:
            continue
        recorder.write(
            "/camera/feedback",
            CameraFeedback(time=arrival, seq=i + 1, time_usec=stamp, viewpoint=i),
            ns(arrival),
        )
    summary = recorder.close()
    assert summary.path is not None
    return summary.path


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _write_recording(tmp_path_factory.mktemp("geotags"))


@pytest.fixture(scope="module")
def written(recording: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    analysis, _series, data = analyze_recording(recording)
    out = tmp_path_factory.mktemp("out")
    files = write_geotags(analysis, data, out, "DJI_{index:04d}.JPG")
    assert files.images == files.located == len(EXPOSURES_S)
    return out


def _expected(te: float) -> tuple[float, float, float, np.ndarray]:
    position, _ = _telemetry(np.array([T0 + te]))
    n, e, d = position[0]
    lat, lon, alt = pymap3d.ned2geodetic(n, e, d, *HOME)
    return float(lat), float(lon), float(alt), position[0]


def test_csv_rows_are_the_telemetry_at_each_exposure(written: Path) -> None:
    with (written / "geotags.csv").open(newline="") as handle:
        reader = csv.DictReader(handle)
        assert tuple(reader.fieldnames or ()) == CSV_COLUMNS
        rows = list(reader)
    assert [r["image_name"] for r in rows] == ["DJI_0001.JPG", "DJI_0002.JPG", "DJI_0003.JPG"]
    camera = load_camera_library()[CAMERA]
    for row, te in zip(rows, EXPOSURES_S, strict=True):
        lat, lon, alt, ned = _expected(te)
        # Telemetry is sampled at 10 Hz and interpolated linearly: within a few cm.
        assert float(row["latitude_deg"]) == pytest.approx(lat, abs=5e-7)
        assert float(row["longitude_deg"]) == pytest.approx(lon, abs=5e-7)
        assert float(row["altitude_amsl_m"]) == pytest.approx(alt, abs=0.02)
        assert float(row["altitude_above_takeoff_m"]) == pytest.approx(-ned[2], abs=0.02)
        assert float(row["unix_time_s"]) == pytest.approx(T0 + te, abs=1e-6)
        assert row["utc_time"].endswith("Z") and row["utc_time"].startswith("2025-10-09T")
        assert float(row["roll_deg"]) == pytest.approx(0.5)
        assert float(row["pitch_deg"]) == pytest.approx(-3.0)
        yaw = (170.0 + 4.0 * te + 180.0) % 360.0 - 180.0
        assert float(row["yaw_deg"]) == pytest.approx(yaw, abs=0.05)
        _, velocity = _telemetry(np.array([T0 + te]))
        speed = float(np.linalg.norm(velocity[0]))
        assert float(row["speed_m_s"]) == pytest.approx(speed, abs=0.15)
        blur = float(row["speed_m_s"]) * camera.shutter_s / camera.gsd(ALTITUDE)
        assert float(row["blur_px"]) == pytest.approx(blur, abs=1e-3)
        viewpoint = int(row["viewpoint"])
        target = np.array([10.0 * viewpoint, 0.0, -ALTITUDE])
        assert float(row["distance_to_viewpoint_m"]) == pytest.approx(
            float(np.linalg.norm(ned - target)), abs=0.05
        )
        assert row["time_source"] == "CAMERA_TRIGGER time_usec (UTC)"


def test_geo_txt_reads_as_opendronemap_reads_it(written: Path) -> None:
    lines = (written / "geo.txt").read_text().strip().split("\n")
    assert lines[0] == "EPSG:4326"
    assert len(lines) == 1 + len(EXPOSURES_S)
    for line, te in zip(lines[1:], EXPOSURES_S, strict=True):
        parts = line.split()  # ODM: name x y [z] [yaw pitch roll] [h_acc v_acc]
        assert len(parts) == 7
        x, y, z = (float(p) for p in parts[1:4])
        lat, lon, alt, _ = _expected(te)
        assert (x, y) == (pytest.approx(lon, abs=5e-7), pytest.approx(lat, abs=5e-7))
        assert z == pytest.approx(alt, abs=0.02)
        assert float(parts[6]) == pytest.approx(0.5)  # roll, the 7th column


def test_geojson_footprints_and_paths_for_qgis(written: Path) -> None:
    text = (written / "geotags.geojson").read_text()
    assert geojson.loads(text).is_valid
    # Coordinates from plain json: the geojson package rounds to 6 decimals (0.1 m) on load.
    collection = json.loads(text)
    assert collection["type"] == "FeatureCollection"
    kinds: dict[str, list] = {}
    for feature in collection["features"]:
        kinds.setdefault(feature["properties"]["kind"], []).append(feature)
    assert len(kinds["exposure"]) == len(kinds["footprint"]) == len(EXPOSURES_S)
    assert len(kinds["viewpoint"]) == 3
    assert len(kinds["planned_path"]) == len(kinds["flown_path"]) == 1
    camera = load_camera_library()[CAMERA]
    for exposure, footprint, te in zip(
        kinds["exposure"], kinds["footprint"], EXPOSURES_S, strict=True
    ):
        lat, lon, _alt, ned = _expected(te)
        x, y, _z = exposure["geometry"]["coordinates"]
        assert (x, y) == (pytest.approx(lon, abs=5e-7), pytest.approx(lat, abs=5e-7))
        polygon = shape(footprint["geometry"])
        assert polygon.contains(Point(x, y))
        ring = footprint["geometry"]["coordinates"][0]
        area = sum(a[0] * b[1] - b[0] * a[1] for a, b in itertools.pairwise(ring))
        assert area > 0  # RFC 7946: exterior rings counterclockwise
        width, height = camera.footprint(-ned[2])
        corners = np.array([pymap3d.geodetic2ned(c[1], c[0], HOME[2], *HOME)[:2] for c in ring[:4]])
        sides = np.linalg.norm(np.roll(corners, -1, axis=0) - corners, axis=1)
        assert sorted(sides) == pytest.approx(sorted([width, width, height, height]), rel=2e-3)
    planned = kinds["planned_path"][0]["geometry"]["coordinates"]
    first_n, first_e, _ = pymap3d.geodetic2ned(planned[0][1], planned[0][0], planned[0][2], *HOME)
    last_n, _, _ = pymap3d.geodetic2ned(planned[-1][1], planned[-1][0], planned[-1][2], *HOME)
    assert (first_n, first_e) == (pytest.approx(0.0, abs=0.01), pytest.approx(0.0, abs=0.01))
    assert last_n == pytest.approx(20.0, abs=0.01)
    assert planned[0][2] == pytest.approx(HOME[2] + ALTITUDE, abs=0.01)


def test_boot_clock_feedback_is_put_on_utc(tmp_path: Path) -> None:
    path = _write_recording(tmp_path, feedback="boot")
    _analysis, _series, data = analyze_recording(path, validate=False)
    times, source = exposure_times(data)
    assert "autopilot clock" in source
    # Offset from the fastest arrival (30 ms after exposure): all late by that much at most.
    for (t, viewpoint), te in zip(times, EXPOSURES_S, strict=True):
        assert t - (T0 + te) == pytest.approx(0.03, abs=1e-3)
        assert viewpoint is not None


def test_without_feedback_the_trigger_commands_stand_in(tmp_path: Path) -> None:
    path = _write_recording(tmp_path, feedback="none")
    analysis, _series, data = analyze_recording(path, validate=False)
    times, source = exposure_times(data)
    assert source.startswith("trigger command") and "unconfirmed" in source
    assert [t for t, _ in times] == pytest.approx([T0 + te - 0.01 for te in EXPOSURES_S])
    files = write_geotags(analysis, data, tmp_path / "out")
    rows = list(csv.DictReader(files.csv_path.open(newline="")))
    assert rows[0]["image_name"] == "IMG_0001.JPG" and "unconfirmed" in rows[0]["time_source"]


@pytest.mark.parametrize(
    ("pattern", "complaint"),
    [
        ("DJI.JPG", "needs an {index} field"),
        ("{name}_{index}.JPG", "unknown field {name}"),
        ("DJI_{index:q}.JPG", "Unknown format code"),
        ("my photo {index}.jpg", "without spaces"),
        ("card/{index}.jpg", "without spaces"),
        ("DJI_{index", "not a format pattern"),
        ("IMG{index!s:.0}.JPG", "same name"),
    ],
)
def test_bad_image_name_patterns_are_refused(pattern: str, complaint: str) -> None:
    with pytest.raises(GeotagError) as caught:
        check_image_names(pattern)
    assert complaint in str(caught.value), str(caught.value)
    assert pattern in str(caught.value)


def _analyze_args(
    recording: Path, tmp_path: Path, image_names: str, first_index: int
) -> argparse.Namespace:
    """``onboard analyze RECORDING --out TMP/report --no-plots`` with these image names."""
    return argparse.Namespace(
        recordings=[recording],
        out=tmp_path / "report",
        json=False,
        no_plots=True,
        image_names=image_names,
        first_index=first_index,
    )


def test_analyze_writes_geotags_beside_the_report(
    recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert analyze_command.run(_analyze_args(recording, tmp_path, "DJI_{index:04d}.JPG", 457)) == 0
    out = capsys.readouterr().out
    assert "geotags:" in out and "(3/3 pictures located)" in out
    for name in ("report.md", "geotags.csv", "geo.txt", "geotags.geojson"):
        assert (tmp_path / "report" / name).is_file(), name
    names = [
        line.split()[0] for line in (tmp_path / "report" / "geo.txt").read_text().splitlines()[1:]
    ]
    assert names == ["DJI_0457.JPG", "DJI_0458.JPG", "DJI_0459.JPG"]


def test_analyze_refuses_a_bad_pattern_in_one_line(
    recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert analyze_command.run(_analyze_args(recording, tmp_path, "DJI.JPG", 1)) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and len(captured.err.strip().splitlines()) == 1
    assert "--image-names" in captured.err
    assert not (tmp_path / "report").exists()


def test_geojson_is_plain_json_in_lon_lat_order(written: Path) -> None:
    document = json.loads((written / "geotags.geojson").read_text())
    for feature in document["features"]:
        coordinates = feature["geometry"]["coordinates"]
        flat = np.asarray(
            coordinates if feature["geometry"]["type"] != "Polygon" else coordinates[0]
        ).reshape(-1, np.asarray(coordinates).shape[-1])
        assert np.all(np.abs(flat[:, 0] - HOME[1]) < 0.01)  # x: longitude
        assert np.all(np.abs(flat[:, 1] - HOME[0]) < 0.01)  # y: latitude
    assert math.isfinite(document["features"][0]["properties"]["blur_px"])
