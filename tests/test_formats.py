"""Survey areas from QGroundControl, Google Earth and GIS tools (``onboard.intake``).

The files in tests/data are written as the tools write them (a QGC 4.x plan with QGC's
key names, a Google Earth KML with an inner boundary, a GeoJSON FeatureCollection); each
must give exactly the viewpoints of the equivalent SurveyRequest JSON.
"""

from __future__ import annotations

import argparse
import copy
import io
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from onboard.cameras import load_camera_aliases, load_camera_library
from onboard.cli import main
from onboard.commands.submit import BadRequestFile, load_request_file
from onboard.intake import AreaFileError, Overrides, load_request, read_area_file

DATA = Path(__file__).resolve().parent / "data"
HOME = "47.397742,8.545594,488"
FIELD = [[47.3982, 8.5448], [47.3991, 8.5448], [47.3991, 8.5462], [47.3982, 8.5462]]
POND = [[47.3985, 8.5453], [47.3985, 8.5457], [47.3988, 8.5457], [47.3988, 8.5453]]
SETTINGS = ["--camera", "sony-rx1r2", "--gsd", "0.63", "--overlap-front", "80"]
SETTINGS += ["--overlap-side", "70", "--sweep-angle", "30"]


def _grid(capsys: pytest.CaptureFixture[str], *argv: str) -> dict[str, Any]:
    assert main(["grid", *argv, "--json"]) == 0, capsys.readouterr().err
    return json.loads(capsys.readouterr().out)


def _refused(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    assert main(["grid", *argv]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    return lines[0]


def _viewpoints(summary: dict[str, Any]) -> np.ndarray:
    return np.array([[v["n"], v["e"], v["d"]] for v in summary["viewpoints"]])


def _same_survey(a: dict[str, Any], b: dict[str, Any]) -> None:
    for key in ("camera", "altitude_m", "gsd_m", "overlap_front", "overlap_side"):
        assert a[key] == pytest.approx(b[key]), key
    assert a["sweep_angle_deg"] == pytest.approx(b["sweep_angle_deg"])
    assert a["n_viewpoints"] == b["n_viewpoints"] > 10
    np.testing.assert_allclose(_viewpoints(a), _viewpoints(b), atol=1e-6)


def _request_file(tmp_path: Path, **fields: Any) -> Path:
    path = tmp_path / "request.json"
    path.write_text(json.dumps(fields))
    return path


def _plan() -> dict[str, Any]:
    return json.loads((DATA / "field_survey.plan").read_text())


def _write_plan(tmp_path: Path, plan: dict[str, Any]) -> Path:
    path = tmp_path / "edited.plan"
    path.write_text(json.dumps(plan, indent=4))
    return path


def _calc(plan: dict[str, Any]) -> dict[str, Any]:
    return plan["mission"]["items"][1]["TransectStyleComplexItem"]["CameraCalc"]


# ---- QGroundControl ---------------------------------------------------------------------


def test_qgc_plan_gives_the_viewpoints_of_the_equivalent_json(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from_plan = _grid(capsys, str(DATA / "field_survey.plan"))
    from_json = _grid(capsys, str(DATA / "field_request.json"), "--home", HOME)
    _same_survey(from_plan, from_json)
    assert from_plan["camera"] == "sony-rx1r2"  # QGC's "Sony DSC-RX1R II 35mm" alias
    assert from_plan["gsd_m"] == pytest.approx(0.0063)
    assert from_plan["home"] == [47.397742, 8.545594, 488.0]  # plannedHomePosition
    source = from_plan["source"]
    assert source["format"] == "QGroundControl plan"
    ignored = " | ".join(source["ignored"])
    assert "TurnAroundDistance 10 m" in ignored
    assert "CameraTriggerInTurnAround" in ignored
    assert "2 other mission items" in ignored
    assert any("angle 30" in line for line in source["took"])


def test_qgc_table_lists_what_was_taken_and_ignored(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["grid", str(DATA / "field_survey.plan")]) == 0
    out = capsys.readouterr().out
    head = out.split("\n\n")[0].splitlines()
    assert head[0].endswith("field_survey.plan: QGroundControl plan")
    assert any(line.startswith("  took:    camera: 'Sony DSC-RX1R II 35mm'") for line in head)
    assert any(line.startswith("  ignored: TurnAroundDistance") for line in head)
    assert "GSD:             0.630 cm/px" in out


def test_qgc_distance_set_hover_and_terrain_following(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plan = _plan()
    calc = _calc(plan)
    calc["ValueSetIsDistance"] = True
    calc["DistanceToSurface"] = 40.0
    calc["DistanceMode"] = 3  # above terrain: not flown, said so
    tsci = plan["mission"]["items"][1]["TransectStyleComplexItem"]
    tsci["HoverAndCapture"] = True
    tsci["Refly90Degrees"] = True
    summary = _grid(capsys, str(_write_plan(tmp_path, plan)))
    assert summary["altitude_m"] == pytest.approx(40.0)
    ignored = " | ".join(summary["source"]["ignored"])
    assert "terrain following" in ignored and "check the terrain clearance" in ignored
    assert "HoverAndCapture" in ignored
    assert "--sweep-angle 120" in ignored  # the cross-hatch pass, 90 deg from angle 30


def test_qgc_amsl_altitude_is_made_relative_to_the_planned_home(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plan = _plan()
    calc = _calc(plan)
    calc.update(ValueSetIsDistance=True, DistanceToSurface=528.0, DistanceMode=2)
    summary = _grid(capsys, str(_write_plan(tmp_path, plan)))
    assert summary["altitude_m"] == pytest.approx(528.0 - 488.0)


def test_qgc_4_0_plan_transect_version_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """QGC 4.0-4.2 wrote TransectStyleComplexItem version 1: FollowTerrain in it and
    DistanceToSurfaceRelative in CameraCalc (no DistanceMode)."""
    plan = _plan()
    tsci = plan["mission"]["items"][1]["TransectStyleComplexItem"]
    tsci["version"] = 1
    tsci["FollowTerrain"] = False
    calc = tsci["CameraCalc"]
    del calc["DistanceMode"]
    calc["DistanceToSurfaceRelative"] = True
    calc["version"] = 1
    plan["mission"]["items"][1]["version"] = 4
    del plan["mission"]["items"][1]["splitConcavePolygons"]
    from_v1 = _grid(capsys, str(_write_plan(tmp_path, plan)))
    from_json = _grid(capsys, str(DATA / "field_request.json"), "--home", HOME)
    _same_survey(from_v1, from_json)
    assert not any("terrain" in line for line in from_v1["source"]["ignored"])


def test_qgc_custom_camera_becomes_a_full_spec_or_its_library_twin() -> None:
    cameras = load_camera_library()
    aliases = load_camera_aliases()
    plan = _plan()
    calc = _calc(plan)
    calc.update(
        CameraName="Custom Camera",
        SensorWidth=23.5,
        SensorHeight=15.6,
        FocalLength=16,
        ImageWidth=6000,
        ImageHeight=4000,
    )
    area = read_area_file(json.dumps(plan).encode(), cameras, aliases)
    assert area.request["camera"] == {
        "sensor_width_mm": 23.5,
        "sensor_height_mm": 15.6,
        "focal_length_mm": 16.0,
        "image_width_px": 6000,
        "image_height_px": 4000,
        "name": "qgc-custom",
    }
    # An unknown name whose sensor, lens and image size are a library camera's: that camera.
    calc.update(
        CameraName="DJI Phantom 4 RTK",
        SensorWidth=13.2,
        SensorHeight=8.8,
        FocalLength=8.8,
        ImageWidth=5472,
        ImageHeight=3648,
    )
    area = read_area_file(json.dumps(plan).encode(), cameras, aliases)
    assert area.request["camera"] == "dji-phantom4rtk"


def test_qgc_manual_camera_needs_a_camera_and_keeps_the_altitude(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plan = _plan()
    calc = _calc(plan)
    for key in list(calc):
        if key not in ("AdjustedFootprintFrontal", "AdjustedFootprintSide", "DistanceToSurface"):
            del calc[key]
    calc.update(CameraName="Manual (no camera specs)", DistanceToSurfaceRelative=True, version=1)
    path = _write_plan(tmp_path, plan)
    summary = _grid(capsys, str(path), "--camera", "sony-rx1r2")
    assert summary["altitude_m"] == pytest.approx(48.8)
    assert any("Manual (no camera specs)" in line for line in summary["source"]["ignored"])


def test_options_override_the_plan(capsys: pytest.CaptureFixture[str]) -> None:
    summary = _grid(
        capsys,
        str(DATA / "field_survey.plan"),
        "--altitude",
        "35",
        "--overlap-side",
        "60",
        "--shutter",
        "1/2000",
    )
    assert summary["altitude_m"] == pytest.approx(35.0)
    assert summary["overlap_side"] == pytest.approx(0.6)
    assert summary["shutter_s"] == pytest.approx(0.0005)
    took = " | ".join(summary["source"]["took"])
    # the file's value in the option's units (it said "0.0063", and an overlap "0.6")
    assert "from --altitude (replaces the file's 0.63 cm/px)" in took
    assert "overlap_side: 60 % from --overlap-side (replaces the file's 70 %)" in took


def test_an_overlap_typed_as_a_fraction_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    """``--overlap-front 0.8`` (a request file's fraction) flew 0.8 % front overlap: a
    trigger spacing of 33 m instead of 8 m, pictures that do not overlap."""
    line = _refused(capsys, str(DATA / "field_survey.plan"), "--overlap-front", "0.8")
    assert line == (
        "--overlap-front: is a percentage: 0.8 % overlaps nothing (for 80 % give "
        "--overlap-front 80)"
    )


# ---- KML / KMZ --------------------------------------------------------------------------


def test_kml_with_inner_boundary_matches_json_with_a_hole(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from_kml = _grid(capsys, str(DATA / "field.kml"), *SETTINGS, "--home", HOME)
    request = _request_file(
        tmp_path,
        area=FIELD,
        holes=[POND],
        camera="sony-rx1r2",
        gsd_m=0.0063,
        overlap_front=0.8,
        overlap_side=0.7,
        sweep_angle_deg=30,
    )
    from_json = _grid(capsys, str(request), "--home", HOME)
    _same_survey(from_kml, from_json)
    assert from_kml["area_m2"] == pytest.approx(from_json["area_m2"])
    took = " | ".join(from_kml["source"]["took"])
    assert "1 hole" in took and "North field with pond" in took
    assert any("Gate" in line and "Point" in line for line in from_kml["source"]["ignored"])


@pytest.mark.parametrize(
    "namespace", ["http://earth.google.com/kml/2.1", None], ids=["google-2.1", "none"]
)
def test_older_kml_namespaces_read_the_same(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], namespace: str | None
) -> None:
    text = (
        (DATA / "field.kml").read_text().replace(' xmlns:kml="http://www.opengis.net/kml/2.2"', "")
    )
    ogc = ' xmlns="http://www.opengis.net/kml/2.2"'
    text = text.replace(ogc, f' xmlns="{namespace}"' if namespace else "")
    path = tmp_path / "old.kml"
    path.write_text(text)
    from_old = _grid(capsys, str(path), *SETTINGS, "--home", HOME)
    from_kml = _grid(capsys, str(DATA / "field.kml"), *SETTINGS, "--home", HOME)
    _same_survey(from_old, from_kml)


def test_kmz_is_its_doc_kml(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    kmz = tmp_path / "field.kmz"
    with zipfile.ZipFile(kmz, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("doc.kml", (DATA / "field.kml").read_bytes())
        archive.writestr("files/pond.png", b"\x89PNG\r\n\x1a\n")
    from_kmz = _grid(capsys, str(kmz), *SETTINGS, "--home", HOME)
    from_kml = _grid(capsys, str(DATA / "field.kml"), *SETTINGS, "--home", HOME)
    assert from_kmz["source"]["format"] == "KMZ"
    _same_survey(from_kmz, from_kml)


# ---- GeoJSON ----------------------------------------------------------------------------


def _geojson_polygon() -> dict[str, Any]:
    collection = json.loads((DATA / "field.geojson").read_text())
    return collection["features"][0]["geometry"]


@pytest.mark.parametrize("form", ["FeatureCollection", "Feature", "MultiPolygon"])
def test_geojson_forms_match_the_kml(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], form: str
) -> None:
    if form == "FeatureCollection":
        path = DATA / "field.geojson"
    else:
        polygon = _geojson_polygon()
        doc: dict[str, Any]
        if form == "Feature":
            doc = {"type": "Feature", "properties": {"name": "field"}, "geometry": polygon}
        else:  # the field and, as a second part, a small paddock: the field is surveyed
            paddock = [[[8.547, 47.3982], [8.5472, 47.3982], [8.5472, 47.3983], [8.547, 47.3982]]]
            doc = {"type": "MultiPolygon", "coordinates": [polygon["coordinates"], paddock]}
        path = tmp_path / "area.geojson"
        path.write_text(json.dumps(doc))
    from_geojson = _grid(capsys, str(path), *SETTINGS, "--home", HOME)
    from_kml = _grid(capsys, str(DATA / "field.kml"), *SETTINGS, "--home", HOME)
    _same_survey(from_geojson, from_kml)
    if form != "Feature":
        assert any("submit the others" in line for line in from_geojson["source"]["ignored"])


def test_geojson_coordinates_are_lon_lat() -> None:
    area = read_area_file(
        (DATA / "field.geojson").read_bytes(), load_camera_library(), load_camera_aliases()
    )
    assert area.request["area"][0] == [47.3982, 8.5448]  # [lat, lon] in the request
    assert len(area.request["holes"]) == 1


# ---- refusals ---------------------------------------------------------------------------


def _kml(body: str) -> str:
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n<kml xmlns="http://www.opengis.net/kml/2.2">'
        f"<Document>{body}</Document></kml>"
    )


BAD_FILES = [
    ("no_survey.plan", json.dumps({"fileType": "Plan", "mission": {"items": []}}), "Survey"),
    (
        "point.kml",
        _kml("<Placemark><Point><coordinates>8.5,47.3</coordinates></Point></Placemark>"),
        "no usable polygon",
    ),
    (
        "line.geojson",
        json.dumps({"type": "LineString", "coordinates": [[8.5, 47.3], [8.6, 47.3]]}),
        "no usable polygon",
    ),
    (
        "two_vertices.geojson",
        json.dumps({"type": "Polygon", "coordinates": [[[8.5, 47.3], [8.6, 47.3], [8.5, 47.3]]]}),
        "no usable polygon",
    ),
    (
        "bowtie.kml",
        _kml(
            "<Placemark><Polygon><outerBoundaryIs><LinearRing><coordinates>"
            "8.54,47.39 8.55,47.40 8.55,47.39 8.54,47.40 8.54,47.39</coordinates></LinearRing>"
            "</outerBoundaryIs></Polygon></Placemark>"
        ),
        "Self-intersection",
    ),
    ("broken.kml", "<kml><Document><Placemark>", "not a readable KML"),
    ("drawing.kml", '<svg xmlns="http://www.w3.org/2000/svg"/>', "not a KML document"),
    ("broken.kmz", "PK\x03\x04 this is no zip", "not a readable KMZ"),
    ("empty.kmz", None, "holds no .kml"),
    ("notes.txt", "survey the north field please", "not JSON, KML, KMZ or a QGC plan"),
]


@pytest.mark.parametrize(("name", "body", "expected"), BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_a_file_with_no_usable_polygon_is_refused_naming_it(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    name: str,
    body: str | None,
    expected: str,
) -> None:
    path = tmp_path / name
    if body is None:
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w") as archive:
            archive.writestr("readme.txt", "no kml here")
        path.write_bytes(buffer.getvalue())
    else:
        path.write_text(body)
    line = _refused(capsys, str(path), "--gsd", "1", "--home", HOME)
    assert line.startswith(f"{path}: "), line
    assert expected in line, line


def test_area_without_gsd_or_altitude_says_which_option(
    capsys: pytest.CaptureFixture[str],
) -> None:
    line = _refused(capsys, str(DATA / "field.kml"))
    assert "gsd_m" in line and "--gsd" in line and "--altitude" in line


@pytest.mark.parametrize(
    ("option", "value"),
    [("--overlap-front", "120"), ("--gsd", "abc"), ("--shutter", "1/0"), ("--altitude", "-5")],
)
def test_bad_option_is_one_line_naming_it(
    capsys: pytest.CaptureFixture[str], option: str, value: str
) -> None:
    line = _refused(capsys, str(DATA / "field_survey.plan"), option, value)
    assert line.startswith(f"{option}: "), line


def test_plan_values_are_checked_by_the_request_validator(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plan = _plan()
    _calc(plan)["FrontalOverlap"] = 99  # 0.99 > 0.95: mission.request.check_request says so
    line = _refused(capsys, str(_write_plan(tmp_path, plan)))
    assert "overlap_front: must be in [0, 0.95]" in line


# ---- submit's loading -------------------------------------------------------------------


def _submit_args(request: str, **options: Any) -> argparse.Namespace:
    defaults = dict.fromkeys(
        ("camera", "gsd", "altitude", "overlap_front", "overlap_side", "sweep_angle"), None
    )
    defaults.update(shutter=None, max_blur=None, cameras=None, start=False)
    defaults.update(options)
    return argparse.Namespace(request=request, **defaults)


def test_submit_loads_a_plan_as_a_checked_request(capsys: pytest.CaptureFixture[str]) -> None:
    payload = load_request_file(_submit_args(str(DATA / "field_survey.plan"), start=True))
    request = json.loads(payload)
    assert request["area"] == FIELD and request["camera"] == "sony-rx1r2"
    assert request["start"] is True and request["name"] == "field_survey.plan"
    assert "home" not in request  # the drone flies about its own home
    assert "ignored: TurnAroundDistance" in capsys.readouterr().out


def test_submit_sends_a_request_json_as_written(capsys: pytest.CaptureFixture[str]) -> None:
    path = DATA / "field_request.json"
    assert load_request_file(_submit_args(str(path))) == path.read_bytes()
    assert capsys.readouterr().out == ""


def test_submit_refuses_a_bad_file_before_connecting(tmp_path: Path) -> None:
    path = tmp_path / "point.kml"
    path.write_text(BAD_FILES[1][1] or "")
    with pytest.raises(BadRequestFile, match="no usable polygon"):
        load_request_file(_submit_args(str(path), gsd="1"))


def test_load_request_leaves_the_input_alone() -> None:
    cameras, aliases = load_camera_library(), load_camera_aliases()
    data = (DATA / "field_survey.plan").read_bytes()
    before = copy.deepcopy(data)
    loaded = load_request(data, cameras, aliases, Overrides(gsd_m=0.01))
    assert data == before and json.loads(loaded.payload)["gsd_m"] == 0.01
    with pytest.raises(AreaFileError):
        load_request(b"[1, 2]", cameras, aliases, Overrides())


def test_grid_reads_an_area_from_stdin(capsys: pytest.CaptureFixture[str]) -> None:
    import subprocess
    import sys

    result = subprocess.run(
        [sys.executable, "-m", "onboard.cli", "grid", "-", *SETTINGS, "--home", HOME, "--json"],
        input=(DATA / "field.geojson").read_bytes(),
        cwd=DATA.parent.parent,
        capture_output=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    from_stdin = json.loads(result.stdout)
    assert from_stdin["source"]["file"] == "-" and from_stdin["source"]["format"] == "GeoJSON"
    _same_survey(from_stdin, _grid(capsys, str(DATA / "field.geojson"), *SETTINGS, "--home", HOME))


# ---- what fuzzing the survey files found ------------------------------------------------


def test_a_qgc_plan_with_a_gsd_of_zero_or_less_is_refused_not_replaced(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """``ValueSetIsDistance: false`` with ``ImageDensity`` 0 or -1 silently flew the plan's
    DistanceToSurface instead of the GSD it asked for."""
    for density in (0, -1):
        plan = _plan()
        _calc(plan).update(ValueSetIsDistance=False, ImageDensity=density)
        line = _refused(capsys, str(_write_plan(tmp_path, plan)))
        assert "CameraCalc.ImageDensity: must be > 0 cm/px" in line, line


def test_a_nan_vertex_is_one_line_without_shapelys_warning(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    plan = _plan()
    plan["mission"]["items"][1]["polygon"][0][1] = float("nan")
    line = _refused(capsys, str(_write_plan(tmp_path, plan)))  # one line: no RuntimeWarning
    assert "polygon: no usable polygon: vertex (nan," in line, line


def test_kml_with_bad_coordinates_is_one_short_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """fastkml logged the whole <coordinates> element (namespaces, newlines) to stderr and
    put it twice into the message."""
    text = (DATA / "field.kml").read_text()
    start = text.index("<coordinates>") + len("<coordinates>")
    bad = tmp_path / "bad.kml"
    bad.write_text(text[:start] + "abc,def " + text[start:])
    line = _refused(capsys, str(bad), "--gsd", "1")
    assert "not a readable KML document (Invalid coordinates in <coordinates>" in line, line
    assert len(line) < 300 and "xmlns" not in line


def test_json_nested_too_deeply_and_a_binary_toml_are_refused_without_a_traceback(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    assert "JSON nested too deeply" in _refused(capsys, str(deep))
    binary = tmp_path / "cameras.toml"
    binary.write_bytes(b"\x80\x81\xfe" * 100)
    request = _request_file(tmp_path, area=[[0, 0], [0, 50], [50, 50], [50, 0]], gsd_m=0.01)
    line = _refused(capsys, str(request), "--cameras", str(binary))
    assert f"{binary}: not valid TOML (not UTF-8 at byte 0)" in line, line
