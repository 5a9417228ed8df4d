"""bench/versus_px4_mission.py's estimator check: the velocity estimate against its own
position's rate, on synthetic ground-station samples (no PX4 needed)."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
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


def _lane_log(versus: ModuleType) -> object:
    """PX4's log of a lane north at 4.3 m/s, the vehicle 0.5 m behind its setpoint, PX4's
    velocity setpoint the feed-forward + 0.95 x that, the estimate 0.1 m/s and the truth
    0.05 m/s over the setpoint's speed; a picture every second, the last one in the turn."""
    t = np.arange(0.0, 12.0, 0.02)
    north = 4.3 * t
    zeros = np.zeros_like(t)
    stamp = t * 1e6
    lane = t < 10.5

    def rows(**columns: np.ndarray) -> dict[str, np.ndarray]:
        return {"timestamp": stamp, **columns}

    setpoint_speed = np.where(lane, 4.3, 2.0)
    data = {
        "trajectory_setpoint": rows(
            **{
                "position[0]": north,
                "position[1]": zeros,
                "velocity[0]": setpoint_speed,
                "velocity[1]": zeros,
            }
        ),
        "vehicle_local_position_setpoint": rows(vx=setpoint_speed + 0.95 * 0.5, vy=zeros),
        "vehicle_local_position": rows(
            x=north - 0.5, y=zeros, z=zeros - 30.0, vx=setpoint_speed + 0.1, vy=zeros
        ),
        "vehicle_local_position_groundtruth": rows(vx=setpoint_speed + 0.05, vy=zeros),
        "camera_trigger": {"timestamp": np.arange(1.0, 12.0, 1.0) * 1e6},
    }
    return versus._PictureLog(data, "synthetic.ulg")


def test_the_scatter_at_the_pictures_is_split_into_its_sources(versus: ModuleType) -> None:
    head, lane, other = versus.scatter_from_log(_lane_log(versus))
    assert head.startswith("scatter at the pictures")
    assert "lane pictures (10)" in lane
    assert "PX4 velocity setpoint mean +0.47 sd 0.00 max +0.47" in lane  # MPC_XY_P x 0.5 m
    assert "estimate mean +0.10 sd 0.00 max +0.10" in lane
    assert "truth mean +0.05" in lane
    assert "setpoint ahead of the estimate mean +0.50 sd 0.00 max +0.50 m" in lane
    assert "the other 1 (lane ends and starts): fastest estimate 2.10, truth 2.05" in other


def test_the_scatter_lists_each_picture_when_asked(versus: ModuleType) -> None:
    lines = versus.scatter_from_log(_lane_log(versus), per_picture=True)
    table = lines[lines.index(next(x for x in lines if "setpoint  PX4 vsp" in x)) + 1 :]
    assert len(table) == 11
    index, *speeds = (float(x) for x in table[0].split())
    assert index == 0
    assert speeds == pytest.approx([4.30, 4.775, 4.40, 4.35, 0.50], abs=0.006)
