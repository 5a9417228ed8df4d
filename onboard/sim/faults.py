"""The faults a test can inject into the simulated autopilot, and their checks.

Each fault is a flag or a value the flight logic, the command handler or the camera read
(``SimulatedAutopilot`` holds the public methods that set them, under its lock): the wind
the airframe flies in, an offboard or arming refusal, a stalled take-off, a silent camera.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from onboard.sim.physics import ZERO, Vec3

DEFAULT_ARMING_REFUSAL = "Arming denied: Preflight Fail: ekf2 not ready"


@dataclass(frozen=True)
class Wind:
    """A constant wind plus one gust in [gust_start_s, gust_end_s) on the sim clock (m/s NED)."""

    mean: Vec3 = ZERO
    gust: Vec3 = ZERO
    gust_start_s: float = math.inf
    gust_end_s: float = math.inf

    def at(self, t: float) -> Vec3:
        if self.gust_start_s <= t < self.gust_end_s:
            return (
                self.mean[0] + self.gust[0],
                self.mean[1] + self.gust[1],
                self.mean[2] + self.gust[2],
            )
        return self.mean


@dataclass
class Faults:
    """What is injected right now (guarded by the autopilot's lock)."""

    wind: Wind = field(default_factory=Wind)
    refuse_offboard: bool = False
    refuse_arming: str | None = None
    stall_takeoff: bool = False
    camera_silent: bool = False


def _vec3(name: str, vec: Sequence[float]) -> Vec3:
    if len(vec) != 3 or not all(math.isfinite(float(c)) for c in vec):
        raise ValueError(f"set_wind {name} must be 3 finite numbers, got {vec!r}")
    return (float(vec[0]), float(vec[1]), float(vec[2]))


def wind_from(
    now_s: float,
    mean_ned: Sequence[float],
    gust_ned: Sequence[float],
    gust_start_s: float,
    gust_duration_s: float,
) -> Wind:
    """The wind ``set_wind`` asks for, its gust starting ``gust_start_s`` after ``now_s``;
    ValueError naming the argument if it is not a wind."""
    mean = _vec3("mean_ned", mean_ned)
    gust = _vec3("gust_ned", gust_ned)
    if gust_duration_s < 0 or math.isnan(gust_start_s):
        raise ValueError("set_wind: gust_duration_s must be >= 0 and gust_start_s a number")
    start = now_s + gust_start_s
    return Wind(mean=mean, gust=gust, gust_start_s=start, gust_end_s=start + gust_duration_s)


def check_link_drop(seconds: float) -> float:
    if not (math.isfinite(seconds) and seconds >= 0):
        raise ValueError(f"drop_link seconds must be finite and >= 0, got {seconds}")
    return float(seconds)


def check_battery_percent(percent: float) -> float:
    if not (math.isfinite(percent) and 0.0 <= percent <= 100.0):
        raise ValueError(f"battery percent must be in [0, 100], got {percent}")
    return float(percent)
