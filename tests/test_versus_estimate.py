"""bench/versus_px4_mission.py's estimator check: the velocity estimate against its own
position's rate, on synthetic ground-station samples (no PX4 needed)."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path
from types import ModuleType

import pytest

BENCH = Path(__file__).resolve().parent.parent / "bench" / "versus_px4_mission.py"


@pytest.fixture(scope="module")
def versus() -> ModuleType:
    spec = importlib.util.spec_from_file_location("versus_px4_mission", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _flight(versus: ModuleType, bias_north: float, altitude: float = 30.0) -> object:
    """50 Hz LOCAL_POSITION_NED of a 4.5 m/s lane north whose velocity estimate reads
    ``bias_north`` faster than its position moves."""
    seen = versus.Observed()
    for k in range(50 * 30):
        t = k / 50.0
        seen.positions.append((t, 4.5 * t, 0.0, -altitude, 4.5 + bias_north, 0.0, 0.0))
    return seen


def _figures(line: str) -> tuple[float, float, int]:
    match = re.search(r"RMS ([\d.]+) m/s, max ([\d.]+) m/s \((\d+) windows\)", line)
    assert match is not None, line
    return float(match[1]), float(match[2]), int(match[3])


def test_a_consistent_estimate_shows_no_disagreement(versus: ModuleType) -> None:
    rms, worst, windows = _figures(versus.estimate_line(_flight(versus, 0.0)))
    assert rms < 0.005 and worst < 0.005
    assert windows >= 8


def test_a_velocity_estimate_off_its_position_rate_is_measured(versus: ModuleType) -> None:
    rms, worst, _ = _figures(versus.estimate_line(_flight(versus, 0.3)))
    assert rms == pytest.approx(0.3, abs=0.01)
    assert worst == pytest.approx(0.3, abs=0.01)


def test_windows_on_the_ground_are_left_out(versus: ModuleType) -> None:
    line = versus.estimate_line(_flight(versus, 0.3, altitude=0.5))
    assert line.endswith("not airborne"), line


def test_ground_truth_without_a_ulog_says_where_it_looked(
    versus: ModuleType, tmp_path: Path
) -> None:
    (tmp_path / "log").mkdir()
    assert versus.truth_line(tmp_path) == f"ground truth: no ulog under {tmp_path}"
