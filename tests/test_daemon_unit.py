"""The state machine against the scripted vehicle: preflight refusals, smoothing, status.

Fast and deterministic where the end-to-end tests are slow: the fake vehicle tracks
perfectly, the planner is the real one (in-process), the bus collects what is published.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
from daemon_harness import request_json
from mission_fakes import ground_vehicle

from onboard.cameras import load_camera_library
from onboard.config import config_from_dict
from onboard.mission.daemon import Daemon
from onboard.mission.planner import PlanningJob, run_planning_job
from onboard.mission.states import MissionState
from onboard.planning.smoothing import PolynomialTrajectory
from onboard.testing.bus import CollectingBus
from onboard.testing.fake_vehicle import FakeVehicle
from onboard.testing.recorder import MemoryRecorder
from onboard.vehicle.clock import MonotonicClock


async def _in_process_planner(job: PlanningJob, time_limit_s: float) -> dict[str, Any]:
    return await asyncio.to_thread(run_planning_job, job)


def _daemon(
    tmp_path: Path, **sections: dict[str, Any]
) -> tuple[Daemon, FakeVehicle, CollectingBus]:
    config = config_from_dict(
        {"vehicle": {"takeoff_altitude_m": 5.0}, "record": {"directory": str(tmp_path)}, **sections}
    )
    vehicle = ground_vehicle(MonotonicClock(), telemetry_period_s=0.02)
    bus = CollectingBus()
    recorders: list[MemoryRecorder] = []

    def recorder(mission_id: str, metadata: Any) -> MemoryRecorder:
        recorders.append(MemoryRecorder())
        return recorders[-1]

    daemon = Daemon(
        config,
        vehicle=vehicle,
        bus=bus,
        recorder_factory=recorder,
        cameras=load_camera_library(),
        planner=_in_process_planner,
    )
    return daemon, vehicle, bus


async def _run_to_end(daemon: Daemon) -> None:
    assert daemon._mission_task is not None
    await asyncio.wait_for(daemon._mission_task, timeout=60.0)


async def test_low_battery_is_refused_in_preflight_and_nothing_arms(tmp_path: Path) -> None:
    daemon, vehicle, bus = _daemon(tmp_path)
    vehicle.battery_percent = 30.0  # below battery.min_percent = 40
    reply = await daemon.on_survey(request_json().encode())
    assert reply.accepted
    await _run_to_end(daemon)
    assert [t.to_state for t in daemon.transitions] == [
        "PLANNING",
        "READY",
        "PREFLIGHT",
        "REJECTED",
        "IDLE",
    ]
    assert daemon.last_error is not None
    assert "battery 30 % below battery.min_percent = 40 %" in daemon.last_error
    assert not vehicle.armed and not vehicle.setpoints and not vehicle.offboard_starts
    assert bus.statuses[-1].state == "IDLE" and bus.statuses[-1].last_error == daemon.last_error


async def test_ceiling_below_the_plan_is_refused_in_preflight(tmp_path: Path) -> None:
    # The request asks for 8 m; a take-off altitude above the ceiling fails along the path.
    daemon, vehicle, _ = _daemon(
        tmp_path, vehicle={"takeoff_altitude_m": 25.0}, geofence={"max_altitude_m": 20.0}
    )
    reply = await daemon.on_survey(request_json().encode())
    assert reply.accepted
    await _run_to_end(daemon)
    assert daemon.last_error is not None and "geofence.max_altitude_m = 20 m" in daemon.last_error
    assert not vehicle.armed


async def test_trig_mode_zero_is_refused_before_arming(tmp_path: Path) -> None:
    daemon, vehicle, _ = _daemon(tmp_path)
    vehicle.params["TRIG_MODE"] = 0
    assert (await daemon.on_survey(request_json().encode())).accepted
    await _run_to_end(daemon)
    assert daemon.last_error is not None and "TRIG_MODE" in daemon.last_error
    assert not vehicle.armed


@pytest.mark.parametrize("smoothing", [False, True])
async def test_smoothing_option_flies_the_polynomial_trajectory(
    tmp_path: Path, smoothing: bool
) -> None:
    """The streamer is handed the smoothed trajectory exactly when ``planner.smoothing`` is
    on, and the setpoints sent are its samples (not the pieces')."""
    daemon, _vehicle, bus = _daemon(tmp_path, planner={"smoothing": smoothing})
    assert (await daemon.on_survey(request_json(end_action="hold").encode())).accepted
    while daemon.streamer is None or not daemon.streamer.tracking_started.is_set():
        assert daemon.state not in (MissionState.IDLE, MissionState.REJECTED), daemon.last_error
        await asyncio.sleep(0.01)
    mission = daemon.mission
    assert mission is not None and mission.plan_json is not None and mission.flown is not None
    from onboard.planning.planfile import trajectory_from_plan_json

    pieces = trajectory_from_plan_json(mission.plan_json)
    flown = mission.flown
    assert isinstance(flown, PolynomialTrajectory) == smoothing
    # Same waypoint times, and the smoothed path still passes every viewpoint.
    assert np.allclose(flown.waypoint_times, pieces.waypoint_times)
    positions = flown.sample(np.asarray(pieces.waypoint_times)).position
    assert np.allclose(positions, pieces.waypoint_positions, atol=0.01)
    await asyncio.sleep(0.3)
    recorder = mission.recorder
    assert isinstance(recorder, MemoryRecorder)
    tracked = [m for t, m, _ in recorder.messages if t == "/setpoint" and m.t > 0.05]
    assert len(tracked) >= 5
    for setpoint in tracked[-5:]:  # what was sent is what the flown trajectory says
        assert np.allclose(setpoint.position_ned, flown.sample(setpoint.t).position, atol=1e-6)
    if smoothing:
        # the polynomials and the pieces differ between viewpoints (the midpoint position
        # is one of the fit's conditions, its velocity is not): the flag was obeyed
        t_mid = 0.5 * (pieces.waypoint_times[0] + pieces.waypoint_times[1])
        assert not np.allclose(
            flown.sample(t_mid).velocity, pieces.sample(t_mid).velocity, atol=1e-3
        )
        assert any("smoothed trajectory" in e.message for e in bus.events)
    daemon.abort("test over")
    await _run_to_end(daemon)


async def test_status_is_published_on_every_transition_and_plan_is_recorded(tmp_path: Path) -> None:
    daemon, _, bus = _daemon(tmp_path)
    assert (await daemon.on_survey(request_json(start=False).encode())).accepted
    while daemon.state != MissionState.READY:
        await asyncio.sleep(0.01)
    states = [s.state for s in bus.statuses]
    assert states[:2] == ["PLANNING", "READY"]
    mission = daemon.mission
    assert mission is not None and isinstance(mission.recorder, MemoryRecorder)
    topics = {topic for topic, _message, _t in mission.recorder.messages}
    assert {
        "/survey/request",
        "/survey/viewpoints",
        "/survey/plan",
        "/path/planned",
        "/state",
        "/status",
        "/events",
    } <= topics
    plan = mission.plan_record
    assert plan is not None and plan.duration_s > 0 and plan.pieces
    # The camera's own v_blur, no blanket margin: the plan carries PX4's predicted flight,
    # every viewpoint passed within it (onboard/prediction.py), and the airframe's drag.
    assert plan.v_blur == pytest.approx(mission.task.limits.v_blur)
    assert plan.drag_per_s == 1.0  # the px4-sih-quadx profile
    prediction = plan.prediction
    assert prediction is not None and prediction.blur_ok
    assert len(prediction.viewpoints) == len(plan.waypoint_times)
    assert all(p.speed_m_s <= plan.v_blur for p in prediction.viewpoints)
    # the lanes' own speed bound (under v_blur) reaches the recording with each passage
    lane_bounds = [p.leg_speed_bound_m_s for p in prediction.viewpoints]
    assert any(b is not None for b in lane_bounds)
    assert all(b is None or 0.0 < b <= plan.v_blur for b in lane_bounds)
    msgspec.json.encode(plan)  # serialisable as it goes on Zenoh and into MCAP
    daemon.abort("test over")
    await _run_to_end(daemon)
    assert daemon.state == MissionState.IDLE


async def test_a_home_that_arrives_after_the_request_is_recorded_before_arming(
    tmp_path: Path,
) -> None:
    """A NED request can reach the daemon before the autopilot's HOME_POSITION: the
    viewpoints are recorded again, with that home, once preflight has it (make demo lost
    its geotags to this race)."""
    daemon, vehicle, _ = _daemon(tmp_path)
    vehicle.home_lla = None  # the autopilot's HOME_POSITION has not arrived yet
    assert (await daemon.on_survey(request_json().encode())).accepted
    mission = daemon.mission
    assert mission is not None and mission.task.home is None
    home = (47.397742, 8.545594, 488.0)
    vehicle.home_lla = home
    while daemon.state not in (MissionState.ARMING, MissionState.TAKEOFF, MissionState.SURVEY):
        assert daemon.state != MissionState.IDLE, daemon.last_error
        await asyncio.sleep(0.01)
    recorder = mission.recorder  # the mission lets go of it when it ends
    daemon.abort("test over")
    await _run_to_end(daemon)
    assert isinstance(recorder, MemoryRecorder)
    records = [m for topic, m, _t in recorder.messages if topic == "/survey/viewpoints"]
    assert len(records) == 2
    assert records[0].home_lat_deg is None  # what was known when the request came
    last = records[-1]
    assert (last.home_lat_deg, last.home_lon_deg, last.home_alt_m) == home
    assert [v.position_ned for v in last.viewpoints] == [
        v.position_ned for v in records[0].viewpoints
    ]
