"""``onboard grid``: the printed figures, the JSON, the plot, and clean refusals."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from onboard.cli import main

REPO = Path(__file__).resolve().parent.parent
EXAMPLES = REPO / "examples"


def test_survey_demo_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["grid", str(EXAMPLES / "survey_demo.json")]) == 0
    out = capsys.readouterr().out
    # 1 cm/px with the Mavic 3E: H = 0.01 * 12.29 * 5280 / 17.3 = 37.51 m;
    # v_blur = rho * GSD / T_s = 0.5 px * 0.01 m/px / 0.001 s = 5 m/s
    assert "altitude:        37.51 m" in out
    assert "GSD:             1.000 cm/px" in out
    assert "v_blur:          5.00 m/s" in out
    assert "lane spacing:" in out and "trigger spacing:" in out and "sweep angle:" in out
    rows = [line for line in out.splitlines() if line.strip() and line.split()[0].isdigit()]
    n_viewpoints = int(
        next(line for line in out.splitlines() if line.startswith("viewpoints:")).split()[1]
    )
    assert len(rows) == n_viewpoints > 0
    assert all(float(row.split()[4]) == pytest.approx(-37.51, abs=0.01) for row in rows)


def test_paper_flight_json_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plot = tmp_path / "paper.png"
    assert main(["grid", str(EXAMPLES / "paper_flight.json"), "--json", "--plot", str(plot)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["camera"] == "gopro-hero8-wide"
    assert summary["altitude_m"] == 10.0
    # 40 m x 30 m, footprint 18.98 x 14.23 m at 50 %/50 %: 3 lanes of 5 images
    assert summary["n_lanes"] == 3 and summary["n_viewpoints"] == 15
    assert summary["u_max"] == 10.5
    assert len(summary["viewpoints"]) == 15
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert plot.stat().st_size > 20_000


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ('{"area_ned": [[0,0],[10,0],[10,10]], "gsd_m": "two"}', "gsd_m"),
        (
            '{"area_ned": [[0,0],[10,0],[10,10]], "gsd_m": 0.01, "overlap_side": 0.99}',
            "overlap_side",
        ),
        ('{"area_ned": [[0,0],[10,10],[10,0],[0,10]], "gsd_m": 0.01}', "area_ned"),
        ('{"area_ned": [[0,0],[10,0],[10,10]], "gsd_m": 0.05}', "gsd_m"),
        ('{"area_ned": [[0,0],[10,0],[10,10]], "gsd_m": 0.01, "camera": "nope"}', "camera"),
        ('{"area_ned": [[0,0],[10,0],[10,10]], "altitude_m": 30, "shutter_s": -1}', "shutter_s"),
        ('{"area_ned": [[0,0],[10,0],[10,10]], "gsd_m": 0.01, "colour": "red"}', "colour"),
    ],
)
def test_bad_request_exits_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], body: str, field: str
) -> None:
    request = tmp_path / "request.json"
    request.write_text(body)
    plot = tmp_path / "never.png"
    assert main(["grid", str(request), "--plot", str(plot)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{field}: "), captured.err
    assert not plot.exists()


_TRIANGLE = [[47.0, 8.0], [47.001, 8.0], [47.001, 8.001]]


@pytest.mark.parametrize(
    ("body", "line"),
    [
        (  # the daemon's vertex cap: the ground used to grid this (slowly) and say yes
            {"area_ned": [[i % 97, (i * 7) % 89] for i in range(10_001)], "altitude_m": 30},
            "area_ned: 10001 vertices; at most 10000 accepted",
        ),
        (
            {
                "area_ned": [[0, 0], [50, 0], [50, 50]],
                "altitude_m": 30,
                "holes_ned": [[[1, 1], [2, 1], [2, 2]]] * 3334,
            },
            "holes_ned: 3334 holes, 10002 vertices in all; at most 10000 accepted",
        ),
        (  # the daemon's coordinate ranges, in its words and with its field path
            {"area": [[91.0, 8.0], *_TRIANGLE], "altitude_m": 30},
            "area[0][0]: latitude must be in [-90, 90] deg",
        ),
        (
            {"area": [*_TRIANGLE, [47.0, 181.0]], "altitude_m": 30},
            "area[3][1]: longitude must be in [-180, 180] deg",
        ),
        (
            {"area": _TRIANGLE, "home": [47.0, -200.0, 400.0], "altitude_m": 30},
            "home[1]: longitude must be in [-180, 180] deg",
        ),
    ],
)
def test_grid_refuses_what_the_daemon_refuses(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], body: dict[str, object], line: str
) -> None:
    """``onboard grid`` runs the daemon's decoder (``mission.request``): its caps and ranges,
    with the reason the daemon replies (tests/test_bad_input.py compares the two live)."""
    request = tmp_path / "request.json"
    request.write_text(json.dumps(body))
    assert main(["grid", str(request)]) == 2
    assert capsys.readouterr().err.strip() == line


def test_missing_file_and_bad_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["grid", str(tmp_path / "absent.json")]) == 2
    assert capsys.readouterr().err.startswith("request: cannot read")
    config = tmp_path / "bad.toml"
    config.write_text("[survey]\noverlap_front = 2.0\n")
    assert main(["grid", str(EXAMPLES / "paper_flight.json"), "--config", str(config)]) == 2
    assert "overlap_front" in capsys.readouterr().err


def test_an_endless_request_file_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    """/dev/zero was read until a MemoryError traceback (or the OOM killer)."""
    assert main(["grid", "/dev/zero"]) == 2
    line = "request: cannot read /dev/zero: more than 67108864 bytes (64 MiB)"
    assert capsys.readouterr().err.strip() == line


def test_wgs84_request_with_home_option(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    request = tmp_path / "wgs.json"
    request.write_text(
        json.dumps(
            {
                "area": [
                    [47.3980, 8.5450],
                    [47.3986, 8.5450],
                    [47.3986, 8.5460],
                    [47.3980, 8.5460],
                ],
                "camera": "gopro-hero8-wide",
                "altitude_m": 20.0,
            }
        )
    )
    assert main(["grid", str(request)]) == 2
    assert capsys.readouterr().err.startswith("home: ")
    assert main(["grid", str(request), "--home", "47.397742,8.545594,488", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    # the area is 29 to 95 m north and 45 m west to 31 m east of home: 66.7 m x 75.4 m
    assert summary["area_m2"] == pytest.approx(66.7 * 75.4, rel=0.02)
    assert summary["home"] == [47.397742, 8.545594, 488.0]


BAD_HOMES = {  # --home: the one line it gets
    "89.9999,45,10": "--home: latitude must be in [-89, 89] deg, got 89.9999",
    "nan,8.5,400": "--home: must be finite numbers, got [nan, 8.5, 400.0]",
    "47.4,8.5,1e9": "--home: altitude must be in [-500, 10000] m, got 1000000000.0",
    "47.4,8.5": "home: --home must be LAT,LON,ALT, got '47.4,8.5'",
}


@pytest.mark.parametrize(("home", "line"), BAD_HOMES.items())
def test_a_bad_home_option_is_named_as_typed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], home: str, line: str
) -> None:
    """The refusal named ``home_lla``, the decoder's word for the vehicle's home."""
    request = tmp_path / "wgs.json"
    request.write_text(
        json.dumps(
            {
                "area": [[47.3980, 8.5450], [47.3986, 8.5450], [47.3986, 8.5460]],
                "camera": "gopro-hero8-wide",
                "altitude_m": 20.0,
            }
        )
    )
    assert main(["grid", str(request), "--home", home]) == 2
    assert capsys.readouterr().err.strip() == line


def test_entry_point_subprocess(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "onboard.cli", "grid", str(EXAMPLES / "paper_flight.json")],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert "viewpoints:      15" in result.stdout


@pytest.mark.parametrize("name", ["missing-dir/x.png", "grid.xyz", "a-directory"])
def test_a_plot_it_cannot_write_is_refused_before_the_grid(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str
) -> None:
    """A missing directory printed the whole grid and exited 1; ``grid.xyz`` was
    matplotlib's traceback."""
    (tmp_path / "a-directory").mkdir()
    target = tmp_path / name
    assert main(["grid", str(EXAMPLES / "survey_demo.json"), "--plot", str(target)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"--plot: cannot write {target}: "), err
