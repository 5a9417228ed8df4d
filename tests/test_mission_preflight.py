"""Preflight's battery-endurance and path-geofence rules, and the flight-time budget."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.config import config_from_dict
from onboard.mission.preflight import (
    PreflightFacts,
    battery_needed_percent,
    check_preflight,
    planned_flight_s,
    preflight_facts,
)
from onboard.vehicle.protocol import Health, TelemetrySnapshot

CONFIG = config_from_dict({"vehicle": {"takeoff_altitude_m": 10.0}})
SAFE_PATH = np.array([[0.0, 0.0, -10.0], [30.0, 40.0, -20.0]])


def _facts(**changes: object) -> PreflightFacts:
    base: dict[str, object] = dict(
        connected=True,
        local_position_ok=True,
        global_position_ok=True,
        home_position_ok=True,
        armable=True,
        armed=False,
        in_air=False,
        battery_percent=95.0,
        planned_flight_s=300.0,
        path_ned=SAFE_PATH,
        camera_problem=None,
        other_mission_active=False,
    )
    return PreflightFacts(**{**base, **changes})  # type: ignore[arg-type]


def test_the_flight_budget_adds_takeoff_and_landing_to_the_survey() -> None:
    # 10 m at 1 m/s + 5 s, the survey, 20 m at 0.7 m/s + 10 s
    assert planned_flight_s(CONFIG, 100.0, 20.0) == pytest.approx(15.0 + 100.0 + 20.0 / 0.7 + 10.0)


def test_a_sound_plan_passes() -> None:
    assert check_preflight(CONFIG, _facts()).ok


def test_a_battery_that_cannot_fly_the_planned_time_plus_reserve_is_refused() -> None:
    # 1500 s endurance, 25 % reserve: 900 s of flight needs 60 + 25 = 85 %
    assert battery_needed_percent(CONFIG, 900.0) == pytest.approx(85.0)
    assert check_preflight(CONFIG, _facts(battery_percent=86.0, planned_flight_s=900.0)).ok
    result = check_preflight(CONFIG, _facts(battery_percent=84.0, planned_flight_s=900.0))
    assert result.failures == (
        "battery 84 % cannot fly the planned 900 s plus the 25 % reserve (85 % needed)",
    )


def test_an_unknown_battery_is_refused() -> None:
    result = check_preflight(CONFIG, _facts(battery_percent=math.nan))
    assert result.failures == ("battery level unknown",)


@pytest.mark.parametrize(
    ("path", "failure"),
    [
        (
            [[0.0, 0.0, -10.0], [0.0, 0.0, -130.0]],
            "plan climbs to 130.0 m, above geofence.max_altitude_m = 120 m",
        ),
        (
            [[0.0, 0.0, -10.0], [5.0, 0.0, -2.0]],
            "plan descends to 2.0 m, below geofence.min_altitude_m = 5 m",
        ),
        (
            [[0.0, 0.0, -10.0], [1200.0, 1600.0, -10.0]],
            "plan reaches 2000 m from home, beyond geofence.max_distance_m = 2000 m",
        ),
        (
            [[0.0, 0.0, -10.0], [math.nan, 0.0, -10.0]],
            "plan has no finite path to check against the geofence",
        ),
        (np.empty((0, 3)), "plan has no finite path to check against the geofence"),
    ],
    ids=["ceiling", "floor", "distance", "non-finite", "empty"],
)
def test_a_path_outside_the_geofence_is_refused(path: object, failure: str) -> None:
    path_ned = np.asarray(path, dtype=float)
    if failure.startswith("plan reaches"):
        path_ned[1, 0] += 1e-3  # just beyond the fence
    assert check_preflight(CONFIG, _facts(path_ned=path_ned)).failures == (failure,)


def test_every_failure_is_listed_not_only_the_first() -> None:
    result = check_preflight(
        CONFIG, _facts(battery_percent=30.0, path_ned=np.array([[0.0, 0.0, -150.0]]), armed=True)
    )
    assert len(result.failures) == 4
    assert result.summary().count("; ") == 3


def test_facts_judge_the_link_on_the_snapshots_own_clock() -> None:
    snap = TelemetrySnapshot(last_telemetry_s=500.0, battery_percent=80.0)
    health = Health(True, True, True, True)
    common = dict(
        survey_s=60.0,
        survey_altitude_m=10.0,
        path_ned=SAFE_PATH,
        health=health,
        camera_problem=None,
    )
    assert preflight_facts(CONFIG, snap, 501.9, **common).connected  # type: ignore[arg-type]
    assert not preflight_facts(CONFIG, snap, 502.1, **common).connected  # type: ignore[arg-type]
    never = TelemetrySnapshot()
    facts = preflight_facts(CONFIG, never, 0.0, **common)  # type: ignore[arg-type]
    assert not facts.connected and facts.planned_flight_s == planned_flight_s(CONFIG, 60.0, 10.0)
    no_health = preflight_facts(CONFIG, snap, 501.0, **{**common, "health": None})  # type: ignore[arg-type]
    assert not (no_health.local_position_ok or no_health.home_position_ok or no_health.armable)
