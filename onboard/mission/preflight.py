"""Preflight: every check that must pass before anything arms (DESIGN.md, "Flying").

Pure: the daemon gathers the facts (health, battery, TRIG_MODE, the plan's samples) and this
module decides, so each rule is tested on its own and the list of failures is complete, not
just the first. The take-off and landing time the battery must also afford is budgeted here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from onboard.config import Config
from onboard.vehicle.protocol import Health, TelemetrySnapshot

TAKEOFF_CLIMB_M_S = 1.0  # PX4 climbs at ~1.4 m/s on TAKEOFF; budget conservatively
TAKEOFF_MARGIN_S = 5.0
LAND_DESCENT_M_S = 0.7  # PX4's MPC_LAND_SPEED, the slowest part of a landing
LAND_MARGIN_S = 10.0
#: telemetry older than this (on the vehicle's clock) is no connected vehicle
CONNECTED_WITHIN_S = 2.0
#: samples along the plan checked against the geofence
PATH_SAMPLES = 400

# The camera rule (TRIG_MODE = 0 silently drops every picture) is the camera backend's own
# preflight (onboard/vehicle/camera.py); its verdict arrives here as ``camera_problem``.


@dataclass(frozen=True)
class PreflightFacts:
    connected: bool
    local_position_ok: bool
    global_position_ok: bool
    home_position_ok: bool
    armable: bool
    armed: bool
    in_air: bool
    battery_percent: float
    planned_flight_s: float  # take-off + survey + end action
    path_ned: NDArray[np.float64]  # (M, 3) positions sampled along the plan, about home
    camera_problem: str | None  # the camera backend's own preflight verdict (TRIG_MODE...)
    other_mission_active: bool


@dataclass(frozen=True)
class PreflightResult:
    failures: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.failures

    def summary(self) -> str:
        return "; ".join(self.failures) if self.failures else "all checks passed"


def planned_flight_s(config: Config, survey_s: float, survey_altitude_m: float) -> float:
    """Take-off, the survey and the end action (a landing from the survey altitude)."""
    takeoff_s = config.vehicle.takeoff_altitude_m / TAKEOFF_CLIMB_M_S + TAKEOFF_MARGIN_S
    end_s = survey_altitude_m / LAND_DESCENT_M_S + LAND_MARGIN_S
    return takeoff_s + survey_s + end_s


def preflight_facts(
    config: Config,
    snap: TelemetrySnapshot,
    now_s: float,
    *,
    survey_s: float,
    survey_altitude_m: float,
    path_ned: NDArray[np.float64],
    health: Health | None,
    camera_problem: str | None,
) -> PreflightFacts:
    """The facts from the vehicle's snapshot; ``now_s`` is on the snapshot's own clock."""
    return PreflightFacts(
        connected=math.isfinite(snap.last_telemetry_s)
        and now_s - snap.last_telemetry_s < CONNECTED_WITHIN_S,
        local_position_ok=bool(health and health.local_position_ok),
        global_position_ok=bool(health and health.global_position_ok),
        home_position_ok=bool(health and health.home_position_ok),
        armable=bool(health and health.armable),
        armed=snap.armed,
        in_air=snap.in_air,
        battery_percent=snap.battery_percent,
        planned_flight_s=planned_flight_s(config, survey_s, survey_altitude_m),
        path_ned=path_ned,
        camera_problem=camera_problem,
        other_mission_active=False,
    )


def battery_needed_percent(config: Config, planned_flight_s: float) -> float:
    """Charge the planned flight consumes at the configured endurance, plus the reserve."""
    return 100.0 * planned_flight_s / config.battery.endurance_s + config.battery.reserve_percent


def check_preflight(config: Config, facts: PreflightFacts) -> PreflightResult:
    failures: list[str] = []
    if not facts.connected:
        failures.append("vehicle not connected")
    for ok, what in (
        (facts.local_position_ok, "local position"),
        (facts.global_position_ok, "global position"),
        (facts.home_position_ok, "home position"),
    ):
        if not ok:
            failures.append(f"{what} not OK")
    if not facts.armable:
        failures.append("autopilot reports not armable")
    if facts.armed or facts.in_air:
        failures.append("vehicle already armed or in the air: a survey starts on the ground")
    failures.extend(_battery_failures(config, facts))
    failures.extend(_geofence_failures(config, facts.path_ned))
    if facts.camera_problem:
        failures.append(facts.camera_problem)
    if facts.other_mission_active:
        failures.append("another mission is active")
    return PreflightResult(tuple(failures))


def _battery_failures(config: Config, facts: PreflightFacts) -> list[str]:
    failures: list[str] = []
    battery = facts.battery_percent
    if not math.isfinite(battery):
        failures.append("battery level unknown")
    else:
        if battery < config.battery.min_percent:
            failures.append(
                f"battery {battery:.0f} % below battery.min_percent = "
                f"{config.battery.min_percent:g} %"
            )
        needed = battery_needed_percent(config, facts.planned_flight_s)
        if battery < needed:
            failures.append(
                f"battery {battery:.0f} % cannot fly the planned {facts.planned_flight_s:.0f} s "
                f"plus the {config.battery.reserve_percent:g} % reserve ({needed:.0f} % needed)"
            )
    return failures


def _geofence_failures(config: Config, path_ned: NDArray[np.float64]) -> list[str]:
    failures: list[str] = []
    path = np.asarray(path_ned, dtype=float).reshape(-1, 3)
    if path.size == 0 or not np.all(np.isfinite(path)):
        failures.append("plan has no finite path to check against the geofence")
    else:
        altitude = -path[:, 2]
        if altitude.max() > config.geofence.max_altitude_m + 1e-6:
            failures.append(
                f"plan climbs to {altitude.max():.1f} m, above geofence.max_altitude_m = "
                f"{config.geofence.max_altitude_m:g} m"
            )
        if altitude.min() < config.geofence.min_altitude_m - 1e-6:
            failures.append(
                f"plan descends to {altitude.min():.1f} m, below geofence.min_altitude_m = "
                f"{config.geofence.min_altitude_m:g} m"
            )
        distance = np.hypot(path[:, 0], path[:, 1])
        if distance.max() > config.geofence.max_distance_m + 1e-6:
            failures.append(
                f"plan reaches {distance.max():.0f} m from home, beyond "
                f"geofence.max_distance_m = {config.geofence.max_distance_m:g} m"
            )
    return failures
