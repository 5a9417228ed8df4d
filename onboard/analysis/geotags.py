"""Where each picture was taken, for photogrammetry: geotags.csv, geo.txt, GeoJSON.

Photogrammetry tools (OpenDroneMap, Pix4D, Metashape) place each image by its GPS tag;
these files give them the position the autopilot measured at the exposure itself, not at
the trigger command. The exposure time comes from the autopilot's CAMERA_TRIGGER
(``/camera/feedback``): its ``time_usec`` when it is UTC, else its boot-clock stamps put
on UTC by the fastest-arriving message, else the time the message arrived; without any
feedback, the trigger commands stand in (and the files say so). Position, velocity and
attitude are interpolated linearly in the telemetry at that instant, never extrapolated.

- ``geotags.csv``: one row per image (index, name, UTC, lat/lon, altitude AMSL and above
  take-off, yaw/pitch/roll, speed, blur in px, viewpoint and distance to it).
- ``geo.txt``: OpenDroneMap's image geolocation file: a projection line (``EPSG:4326``),
  then ``image_name geo_x geo_y geo_z yaw pitch roll`` (x = longitude, y = latitude,
  degrees; z metres), as ODM's documentation (docs.opendronemap.org, "geo") describes it.
- ``geotags.geojson``: RFC 7946 FeatureCollection ([lon, lat] order, right-hand rings) of
  the image footprints, the exposure points, the viewpoints and the planned and flown
  paths, for QGIS.
"""

from __future__ import annotations

import csv
import math
import string
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from onboard.analysis import metrics as mx
from onboard.record.channels import Topic

if TYPE_CHECKING:
    from onboard.analysis.flight import FlightAnalysis, SurveyInfo
    from onboard.analysis.load import FlightData
    from onboard.survey.camera import Camera

DEFAULT_IMAGE_NAMES = "IMG_{index:04d}.JPG"
UTC_EPOCH_MIN_US = 1_000_000_000_000_000  # 2001-09-09: below this, time_usec is a boot clock
UTC_AGREEMENT_S = 60.0
PATH_SAMPLE_S = 0.2
COORD_DIGITS = 9
"""Decimal places of degrees in the GeoJSON (~0.1 mm); the geojson package rounds to 6
(~0.1 m) unless told, which would bend the footprints."""

CSV_COLUMNS = (
    "image_index",
    "image_name",
    "utc_time",
    "unix_time_s",
    "latitude_deg",
    "longitude_deg",
    "altitude_amsl_m",
    "altitude_above_takeoff_m",
    "yaw_deg",
    "pitch_deg",
    "roll_deg",
    "speed_m_s",
    "blur_px",
    "viewpoint",
    "distance_to_viewpoint_m",
    "time_source",
)


class GeotagError(ValueError):
    """Geotags cannot be written; the message says what the recording or option lacks."""


def check_image_names(pattern: str) -> str:
    """A Python format pattern with one ``{index}`` field (e.g. ``DJI_{index:04d}.JPG``).

    Refused: no ``{index}`` (every image would have one name), any other field, a format
    spec an integer cannot take, and names with whitespace or path separators (geo.txt is
    space-separated, and ODM matches bare file names).
    """
    try:
        fields = [f for _, f, _, _ in string.Formatter().parse(pattern) if f is not None]
    except ValueError as error:
        raise GeotagError(f"--image-names {pattern!r}: not a format pattern ({error})") from None
    if "index" not in fields:
        raise GeotagError(
            f"--image-names {pattern!r}: needs an {{index}} field, e.g. 'DJI_{{index:04d}}.JPG'"
        )
    others = sorted({f for f in fields if f != "index"})
    if others:
        raise GeotagError(
            f"--image-names {pattern!r}: unknown field {{{others[0]}}}; only {{index}} exists"
        )
    try:
        first, second = pattern.format(index=1), pattern.format(index=2)
    except (ValueError, TypeError, KeyError, IndexError) as error:
        raise GeotagError(f"--image-names {pattern!r}: {error}") from None
    if first == second:
        raise GeotagError(f"--image-names {pattern!r}: gives every image the same name")
    if any(c.isspace() for c in first) or "/" in first or "\\" in first or not first:
        raise GeotagError(
            f"--image-names {pattern!r}: names must be bare file names without spaces "
            f"(got {first!r})"
        )
    return pattern


@dataclass(frozen=True)
class Geotag:
    image_index: int
    image_name: str
    unix_time_s: float
    latitude_deg: float
    longitude_deg: float
    altitude_amsl_m: float
    altitude_above_takeoff_m: float
    yaw_deg: float
    pitch_deg: float
    roll_deg: float
    speed_m_s: float
    blur_px: float
    viewpoint: int | None
    distance_to_viewpoint_m: float
    position_ned: tuple[float, float, float]
    time_source: str

    @property
    def utc_time(self) -> str:
        stamp = datetime.fromtimestamp(self.unix_time_s, tz=timezone.utc)
        return stamp.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"

    @property
    def located(self) -> bool:
        return all(
            math.isfinite(v) for v in (self.latitude_deg, self.longitude_deg, self.altitude_amsl_m)
        )


@dataclass
class Geotags:
    tags: list[Geotag]
    home: tuple[float, float, float]
    time_source: str
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class GeotagFiles:
    csv_path: Path
    geo_txt_path: Path
    geojson_path: Path
    images: int
    located: int
    notes: tuple[str, ...]

    @property
    def summary(self) -> str:
        """The files and how many pictures they place, for a terminal."""
        return (
            f"{self.csv_path}, {self.geo_txt_path.name}, {self.geojson_path.name} "
            f"({self.located}/{self.images} pictures located)"
        )


def _home(data: FlightData) -> tuple[float, float, float]:
    vp = data.viewpoints
    if vp is not None:
        lat, lon, alt = vp.home_lat_deg, vp.home_lon_deg, vp.home_alt_m
        if lat is not None and lon is not None and alt is not None:
            return (float(lat), float(lon), float(alt))
    if data.request is not None and data.request.home is not None:
        lat, lon, alt = data.request.home
        return (float(lat), float(lon), float(alt))
    raise GeotagError(
        "no home position in the recording (/survey/viewpoints home_lat_deg...): the NED "
        "positions cannot be put on the map"
    )


def exposure_times(data: FlightData) -> tuple[list[tuple[float, int | None]], str]:
    """(UNIX time, viewpoint) of every picture, and how the times were found."""
    feedback = sorted(data.feedback, key=lambda f: (f.time, f.seq))
    if feedback:
        stamps = np.array([f.time_usec or 0 for f in feedback], dtype=float)
        arrived = np.array([f.time for f in feedback], dtype=float)
        viewpoints = [f.viewpoint for f in feedback]
        if np.all(stamps >= UTC_EPOCH_MIN_US):
            lag = arrived - stamps / 1e6
            if abs(float(np.median(lag))) <= UTC_AGREEMENT_S:
                return (
                    list(zip((stamps / 1e6).tolist(), viewpoints, strict=True)),
                    "CAMERA_TRIGGER time_usec (UTC)",
                )
        if np.all(stamps > 0):
            # A boot clock: the smallest arrival lag is the closest to the true offset.
            offset = float(np.min(arrived - stamps / 1e6))
            return (
                list(zip((stamps / 1e6 + offset).tolist(), viewpoints, strict=True)),
                "CAMERA_TRIGGER time_usec (autopilot clock, put on UTC by the earliest arrival)",
            )
        return list(zip(arrived.tolist(), viewpoints, strict=True)), "CAMERA_TRIGGER arrival"
    triggers = sorted((t for t in data.triggers if t.ok), key=lambda t: t.send_time)
    return (
        [(t.send_time, t.viewpoint) for t in triggers],
        "trigger command (no camera feedback recorded: pictures unconfirmed)",
    )


def _attitude(data: FlightData) -> tuple[np.ndarray, np.ndarray]:
    """(t, [yaw, pitch, roll] deg) with yaw unwrapped so interpolation never spins."""
    from onboard.comms.messages import AttitudeRecord

    rows = []
    for message in data.recording.topic(Topic.ATTITUDE):
        try:
            record = message.decode_as(AttitudeRecord)
        except Exception:
            continue
        rows.append(
            [
                record.time,
                math.nan if record.yaw_deg is None else record.yaw_deg,
                math.nan if record.pitch_deg is None else record.pitch_deg,
                math.nan if record.roll_deg is None else record.roll_deg,
            ]
        )
    table = np.asarray(rows, dtype=float).reshape(-1, 4)
    table = table[np.argsort(table[:, 0], kind="stable")]
    table = table[np.isfinite(table).all(axis=1)]
    if len(table):
        table[:, 1] = np.degrees(np.unwrap(np.radians(table[:, 1])))
    return table[:, 0], table[:, 1:]


@dataclass(frozen=True)
class _AtExposure:
    """The telemetry interpolated at each exposure time: one row per picture."""

    position: np.ndarray
    speed: np.ndarray
    attitude: np.ndarray
    """[yaw, pitch, roll] deg"""
    geodetic: np.ndarray
    """[lat, lon, alt AMSL]"""


def _at_exposures(
    data: FlightData, times: np.ndarray, home: tuple[float, float, float]
) -> _AtExposure:
    from onboard.survey.geo import ned_to_geodetic

    position = mx.interpolate(times, data.telemetry_position.t, data.telemetry_position.values)
    velocity = mx.interpolate(times, data.telemetry_velocity.t, data.telemetry_velocity.values)
    t_att, att = _attitude(data)
    attitude = mx.interpolate(times, t_att, att) if len(t_att) else np.full((len(times), 3), np.nan)
    return _AtExposure(
        position=position,
        speed=np.linalg.norm(velocity, axis=1) if len(times) else np.zeros(0),
        attitude=attitude,
        geodetic=ned_to_geodetic(position, home) if len(times) else np.zeros((0, 3)),
    )


def _blur_px(speed: np.ndarray, survey: SurveyInfo | None) -> np.ndarray:
    """Blur of each picture; NaN where the exposure or the GSD is unknown."""
    if survey is None or not (
        math.isfinite(survey.shutter_s) and math.isfinite(survey.gsd_m) and survey.gsd_m > 0
    ):
        return np.full(len(speed), np.nan)
    return mx.blur_px(speed, survey.shutter_s, survey.gsd_m)


def _viewpoint_targets(data: FlightData) -> np.ndarray:
    if data.viewpoints is None or not data.viewpoints.viewpoints:
        return np.zeros((0, 3))
    return np.array([v.position_ned for v in data.viewpoints.viewpoints], dtype=float)


def _viewpoint_of(
    position: np.ndarray, viewpoint: int | None, targets: np.ndarray
) -> tuple[int | None, float]:
    """The picture's viewpoint (the nearest where the feedback names none) and its distance."""
    if viewpoint is None and len(targets) and np.isfinite(position).all():
        viewpoint = int(np.argmin(np.linalg.norm(targets - position, axis=1)))
    if viewpoint is None or not 0 <= viewpoint < len(targets):
        return viewpoint, math.nan
    return viewpoint, float(np.linalg.norm(position - targets[viewpoint]))


def compute_geotags(
    analysis: FlightAnalysis,
    data: FlightData,
    image_names: str = DEFAULT_IMAGE_NAMES,
    first_index: int = 1,
) -> Geotags:
    check_image_names(image_names)
    if first_index < 0:
        raise GeotagError(f"--first-index: must be >= 0, got {first_index}")
    home = _home(data)
    exposures, source = exposure_times(data)
    notes: list[str] = []
    if not exposures:
        notes.append("no camera feedback and no trigger: no pictures to geotag")
    at = _at_exposures(data, np.array([t for t, _ in exposures], dtype=float), home)
    blur = _blur_px(at.speed, analysis.survey)
    targets = _viewpoint_targets(data)
    tags: list[Geotag] = []
    for k, (t, named) in enumerate(exposures):
        p = at.position[k]
        viewpoint, distance = _viewpoint_of(p, named, targets)
        index = first_index + k
        tags.append(
            Geotag(
                image_index=index,
                image_name=image_names.format(index=index),
                unix_time_s=float(t),
                latitude_deg=float(at.geodetic[k, 0]),
                longitude_deg=float(at.geodetic[k, 1]),
                altitude_amsl_m=float(at.geodetic[k, 2]),
                altitude_above_takeoff_m=float(-p[2]),
                yaw_deg=float((at.attitude[k, 0] + 180.0) % 360.0 - 180.0),
                pitch_deg=float(at.attitude[k, 1]),
                roll_deg=float(at.attitude[k, 2]),
                speed_m_s=float(at.speed[k]),
                blur_px=float(blur[k]),
                viewpoint=viewpoint,
                distance_to_viewpoint_m=distance,
                position_ned=(float(p[0]), float(p[1]), float(p[2])),
                time_source=source,
            )
        )
    missing = [t.image_name for t in tags if not t.located]
    if missing:
        notes.append(
            f"{len(missing)} picture(s) outside the telemetry (not located, left out of "
            f"geo.txt): {', '.join(missing[:5])}"
        )
    return Geotags(tags=tags, home=home, time_source=source, notes=notes)


def _number(value: float, digits: int) -> str:
    return f"{value:.{digits}f}" if math.isfinite(value) else ""


def write_geotags_csv(geotags: Geotags, path: Path) -> None:
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_COLUMNS)
        for tag in geotags.tags:
            writer.writerow(
                [
                    tag.image_index,
                    tag.image_name,
                    tag.utc_time,
                    f"{tag.unix_time_s:.6f}",
                    _number(tag.latitude_deg, 9),
                    _number(tag.longitude_deg, 9),
                    _number(tag.altitude_amsl_m, 3),
                    _number(tag.altitude_above_takeoff_m, 3),
                    _number(tag.yaw_deg, 2),
                    _number(tag.pitch_deg, 2),
                    _number(tag.roll_deg, 2),
                    _number(tag.speed_m_s, 3),
                    _number(tag.blur_px, 3),
                    "" if tag.viewpoint is None else tag.viewpoint,
                    _number(tag.distance_to_viewpoint_m, 3),
                    tag.time_source,
                ]
            )


def write_geo_txt(geotags: Geotags, path: Path) -> None:
    """ODM's geo.txt: ``EPSG:4326`` then ``name lon lat alt [yaw pitch roll]`` per image."""
    lines = ["EPSG:4326"]
    for tag in geotags.tags:
        if not tag.located:
            continue
        line = (
            f"{tag.image_name} {tag.longitude_deg:.9f} {tag.latitude_deg:.9f} "
            f"{tag.altitude_amsl_m:.3f}"
        )
        angles = (tag.yaw_deg, tag.pitch_deg, tag.roll_deg)
        if all(math.isfinite(a) for a in angles):
            line += " " + " ".join(f"{a:.2f}" for a in angles)
        lines.append(line)
    path.write_text("\n".join(lines) + "\n")


def _footprint_ne(
    center: np.ndarray, yaw_deg: float, width_m: float, height_m: float
) -> np.ndarray:
    """Image corners on flat ground: height along the heading, width across it (the
    camera looks straight down, image x to the vehicle's right, as the survey plans it)."""
    yaw = math.radians(yaw_deg)
    forward = np.array([math.cos(yaw), math.sin(yaw)])
    right = np.array([-math.sin(yaw), math.cos(yaw)])
    half_h, half_w = 0.5 * height_m * forward, 0.5 * width_m * right
    c = center[:2]
    return np.array(
        [c + half_h - half_w, c + half_h + half_w, c - half_h + half_w, c - half_h - half_w]
    )


Home = tuple[float, float, float]


def _lonlat(ned: np.ndarray, home: Home, with_alt: bool = False) -> list[list[float]]:
    """GeoJSON positions ([lon, lat] or [lon, lat, alt]) of NED points about ``home``."""
    from onboard.survey.geo import ned_to_geodetic

    geo = ned_to_geodetic(np.asarray(ned, dtype=float).reshape(-1, 3), home)
    if with_alt:
        return [[round(g[1], 9), round(g[0], 9), round(g[2], 3)] for g in geo]
    return [[round(g[1], 9), round(g[0], 9)] for g in geo]


def _point(ned: np.ndarray, home: Home, properties: dict[str, Any]) -> Any:
    import geojson

    return geojson.Feature(
        geometry=geojson.Point(_lonlat(ned, home, with_alt=True)[0], precision=COORD_DIGITS),
        properties=properties,
    )


def _line(ned: np.ndarray, home: Home, properties: dict[str, Any]) -> Any:
    import geojson

    return geojson.Feature(
        geometry=geojson.LineString(_lonlat(ned, home, with_alt=True), precision=COORD_DIGITS),
        properties=properties,
    )


def _exposure_properties(tag: Geotag) -> dict[str, Any]:
    return {
        "kind": "exposure",
        "image_index": tag.image_index,
        "image_name": tag.image_name,
        "utc_time": tag.utc_time,
        "altitude_amsl_m": round(tag.altitude_amsl_m, 3),
        "altitude_above_takeoff_m": round(tag.altitude_above_takeoff_m, 3),
        "yaw_deg": round(tag.yaw_deg, 2) if math.isfinite(tag.yaw_deg) else None,
        "speed_m_s": round(tag.speed_m_s, 3),
        "blur_px": round(tag.blur_px, 3) if math.isfinite(tag.blur_px) else None,
        "viewpoint": tag.viewpoint,
    }


def _footprint(tag: Geotag, camera: Camera, home: Home, properties: dict[str, Any]) -> Any:
    """The picture's ground footprint, a counterclockwise ring as RFC 7946 asks."""
    import geojson
    from shapely.geometry import Polygon
    from shapely.geometry.polygon import orient

    width, height = camera.footprint(tag.altitude_above_takeoff_m)
    corners = _footprint_ne(np.asarray(tag.position_ned), tag.yaw_deg, width, height)
    ring = _lonlat(np.column_stack([corners, np.zeros(4)]), home)
    shell = orient(Polygon(ring), sign=1.0).exterior.coords
    return geojson.Feature(
        geometry=geojson.Polygon([[list(c) for c in shell]], precision=COORD_DIGITS),
        properties={
            **properties,
            "kind": "footprint",
            "width_m": round(width, 3),
            "height_m": round(height, 3),
        },
    )


def _picture_features(geotags: Geotags, camera: Camera | None) -> list[Any]:
    """Each located picture's exposure point, and its footprint where it can be drawn."""
    features: list[Any] = []
    for tag in geotags.tags:
        if not tag.located:
            continue
        properties = _exposure_properties(tag)
        features.append(_point(np.asarray(tag.position_ned), geotags.home, properties))
        if camera is not None and tag.altitude_above_takeoff_m > 0 and math.isfinite(tag.yaw_deg):
            features.append(_footprint(tag, camera, geotags.home, properties))
    return features


def _path_features(analysis: FlightAnalysis, data: FlightData, home: Home) -> list[Any]:
    """The viewpoints, the planned path and the path flown while the trajectory streamed."""
    features: list[Any] = []
    if data.viewpoints is not None:
        for v in data.viewpoints.viewpoints:
            properties = {"kind": "viewpoint", "viewpoint": v.index}
            features.append(_point(np.asarray(v.position_ned), home, properties))
    trajectory = data.trajectory
    if trajectory is not None and trajectory.duration > 0:
        t = np.arange(0.0, trajectory.duration + PATH_SAMPLE_S, PATH_SAMPLE_S)
        planned = trajectory.sample(np.minimum(t, trajectory.duration)).position
        properties = {"kind": "planned_path", "duration_s": round(trajectory.duration, 2)}
        features.append(_line(planned, home, properties))
    tel_t, tel_p = data.telemetry_position.t, data.telemetry_position.values
    if len(tel_t) >= 2:
        times = analysis.times
        start = times.trajectory_start_unix_s if times is not None else tel_t[0]
        end = start + (
            times.streamed_s if times is not None and math.isfinite(times.streamed_s) else math.inf
        )
        window = (tel_t >= start) & (tel_t <= end) & np.isfinite(tel_p).all(axis=1)
        samples = int(np.count_nonzero(window))
        if samples >= 2:
            features.append(_line(tel_p[window], home, {"kind": "flown_path", "samples": samples}))
    return features


def geotags_geojson(geotags: Geotags, analysis: FlightAnalysis, data: FlightData) -> dict[str, Any]:
    """The pictures, their footprints, the viewpoints and both paths, for QGIS."""
    import geojson

    features = _picture_features(geotags, data.camera)
    features += _path_features(analysis, data, geotags.home)
    collection = geojson.FeatureCollection(features)
    if not collection.is_valid:
        raise GeotagError(f"internal: the footprints GeoJSON is not valid ({collection.errors()})")
    document: dict[str, Any] = collection  # a FeatureCollection is a dict (geojson ships no types)
    return document


def write_geotags(
    analysis: FlightAnalysis,
    data: FlightData,
    out_dir: str | Path,
    image_names: str = DEFAULT_IMAGE_NAMES,
    first_index: int = 1,
) -> GeotagFiles:
    """``geotags.csv``, ``geo.txt`` and ``geotags.geojson`` in ``out_dir``."""
    import geojson

    geotags = compute_geotags(analysis, data, image_names, first_index)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = GeotagFiles(
        csv_path=out / "geotags.csv",
        geo_txt_path=out / "geo.txt",
        geojson_path=out / "geotags.geojson",
        images=len(geotags.tags),
        located=sum(t.located for t in geotags.tags),
        notes=tuple(geotags.notes),
    )
    write_geotags_csv(geotags, files.csv_path)
    write_geo_txt(geotags, files.geo_txt_path)
    collection = geotags_geojson(geotags, analysis, data)
    files.geojson_path.write_text(geojson.dumps(collection, indent=1) + "\n")
    return files


def write_geotags_for_recording(
    path: str | Path, out_dir: str | Path, image_names: str = DEFAULT_IMAGE_NAMES
) -> GeotagFiles:
    """Read one recording and write its geotag files (what ``make demo`` ends with)."""
    from onboard.analysis.flight import analyze_recording

    analysis, _series, data = analyze_recording(path, validate=False)
    return write_geotags(analysis, data, out_dir, image_names)
