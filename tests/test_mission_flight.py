"""The mission's safety paths against the fakes, in virtual time (no simulator, no solver).

Each path ends where DESIGN.md says it must: a commanded hold or the end action, the reason
on ``status`` and ``events``, and the recording closed; or, for a pilot who took over,
nothing commanded at all.
"""

from __future__ import annotations

import asyncio
import dataclasses
from pathlib import Path
from typing import Any

import pytest
from mission_fakes import (
    SURVEY_PATH,
    Rig,
    VirtualClock,
    ground_vehicle,
    request,
    rest_to_rest_plan,
    rig,
)

from onboard.comms.messages import Command
from onboard.mission.planner import PlanningJob
from onboard.mission.states import MissionState
from onboard.mission.survey_run import SurveyRun
from onboard.record.writer import RecordingSummary
from onboard.testing.fake_vehicle import FakeVehicle
from onboard.testing.recorder import MemoryRecorder
from onboard.vehicle.protocol import ArmRefused, CommandRefused, FlightMode

S = MissionState


async def _tracking(r: Rig) -> None:
    await r.until(
        lambda: r.daemon.streamer is not None and r.daemon.streamer.tracking_started.is_set(),
        "tracked the plan",
    )


def _errors(r: Rig) -> list[str]:
    return [e.message for e in r.bus.events if e.kind == "error"]


async def test_a_whole_survey_flies_to_its_end_action(tmp_path: Path) -> None:
    r = rig(tmp_path)
    assert (await r.daemon.on_survey(request())).accepted
    await r.finished()
    assert r.states == SURVEY_PATH, r.daemon.last_error
    assert r.daemon.last_error is None
    assert r.vehicle.mode is FlightMode.HOLD and r.vehicle.offboard_starts
    topics = {topic for topic, _m, _t in r.recorders[0].messages}
    assert {"/survey/plan", "/setpoint", "/camera/trigger", "/state"} <= topics


async def test_pilot_take_over_is_never_fought(tmp_path: Path) -> None:
    r = rig(tmp_path)
    assert (await r.daemon.on_survey(request(end_action="land"))).accepted
    await _tracking(r)
    r.vehicle.set_mode(FlightMode.POSCTL)  # the pilot flips the RC switch
    await r.finished()
    assert r.states[-3:] == ["SURVEY", "ABORTING", "IDLE"]
    aborting = [t for t in r.daemon.transitions if t.to_state == "ABORTING"]
    assert aborting[0].reason.endswith("; vehicle left to the pilot")
    assert r.daemon.last_error is not None and r.daemon.last_error.startswith("survey stopped:")
    # nothing commanded: no HOLD, no landing, the vehicle still flies in the pilot's mode
    assert not r.vehicle.hold_commands and r.vehicle.releases
    assert r.vehicle.mode is FlightMode.POSCTL and r.vehicle.in_air


async def test_tracking_error_above_the_limit_aborts_into_hold_and_the_end_action(
    tmp_path: Path,
) -> None:
    r = rig(tmp_path, vehicle={"max_tracking_error_m": 1.0})
    assert (await r.daemon.on_survey(request(end_action="land"))).accepted
    await _tracking(r)
    r.vehicle.track_setpoints = False  # the vehicle stops following: wind, a bad motor
    await r.finished()
    assert r.daemon.last_error is not None
    assert r.daemon.last_error.startswith("tracking error 1."), r.daemon.last_error
    assert r.daemon.last_error.endswith("above vehicle.max_tracking_error_m = 1 m")
    assert r.states[-3:] == ["SURVEY", "ABORTING", "IDLE"]
    assert r.vehicle.hold_commands  # the streamer's HOLD, before the landing
    assert r.vehicle.mode is FlightMode.LAND and not r.vehicle.armed


async def test_battery_below_abort_percent_aborts_in_flight(tmp_path: Path) -> None:
    r = rig(tmp_path, battery={"abort_percent": 30.0})
    assert (await r.daemon.on_survey(request(end_action="rtl"))).accepted
    await _tracking(r)
    r.vehicle.battery_percent = 29.0
    await r.finished()
    assert r.daemon.last_error == "battery 29 % below battery.abort_percent"
    assert r.states[-3:] == ["SURVEY", "ABORTING", "IDLE"]
    assert r.vehicle.hold_commands and r.vehicle.mode is FlightMode.RETURN_TO_LAUNCH


async def test_start_command_flies_a_mission_that_waited_in_ready(tmp_path: Path) -> None:
    r = rig(tmp_path)
    early = await r.daemon.on_command(Command(command="start"))
    assert not early.ok and early.error is not None and early.error.code == "not_ready"
    reply = await r.daemon.on_survey(request(start=False))
    assert reply.accepted and reply.mission_id is not None
    await r.until_state(S.READY)
    for _ in range(1000):  # READY waits for the command, however long the loop runs
        await asyncio.sleep(0)
    assert r.daemon.state is S.READY and not r.vehicle.armed
    stale = await r.daemon.on_command(Command(command="start", mission_id="not-this-one"))
    assert not stale.ok and stale.error is not None and stale.error.field == "mission_id"
    started = await r.daemon.on_command(Command(command="start", mission_id=reply.mission_id))
    assert started.ok and started.mission_id == reply.mission_id
    await r.finished()
    assert r.states[-4:] == ["TAKEOFF", "SURVEY", "FINISHING", "IDLE"], r.daemon.last_error
    assert any(e.message == "start commanded" for e in r.bus.events)


async def test_abort_during_planning_kills_the_planner_and_nothing_flies(tmp_path: Path) -> None:
    cancelled = asyncio.Event()

    async def slow_planner(job: PlanningJob, time_limit_s: float) -> dict[str, Any]:
        try:
            await asyncio.Event().wait()
        finally:
            cancelled.set()
        raise AssertionError("unreachable")

    r = rig(tmp_path, planner=slow_planner)
    assert (await r.daemon.on_survey(request())).accepted
    await asyncio.sleep(0)
    assert r.daemon.state is S.PLANNING
    assert (await r.daemon.on_command(Command(command="abort"))).ok
    await r.finished()
    assert cancelled.is_set()
    assert r.states == ["PLANNING", "IDLE"]
    assert r.daemon.last_error == "abort commanded by the ground station"
    assert not r.vehicle.armed and not r.vehicle.setpoints


class _SlowTakeoff(FakeVehicle):
    """Climbs, and never reports the take-off altitude (until cancelled)."""

    takeoff_cancelled = False

    async def takeoff(self, altitude_m: float) -> None:
        self.in_air = True
        try:
            await asyncio.Event().wait()
        except asyncio.CancelledError:
            self.takeoff_cancelled = True
            raise


async def test_abort_during_takeoff_gives_up_the_climb_holds_and_lands(tmp_path: Path) -> None:
    clock = VirtualClock()
    r = rig(tmp_path, clock=clock, vehicle_fake=ground_vehicle(clock, _SlowTakeoff))
    assert (await r.daemon.on_survey(request(end_action="land"))).accepted
    await r.until_state(S.TAKEOFF)
    assert (await r.daemon.on_command(Command(command="abort"))).ok
    await r.finished()
    assert isinstance(r.vehicle, _SlowTakeoff) and r.vehicle.takeoff_cancelled
    assert r.states[-3:] == ["TAKEOFF", "ABORTING", "IDLE"]
    assert any(e.message == "HOLD commanded" for e in r.bus.events)
    assert r.vehicle.mode is FlightMode.LAND and not r.vehicle.setpoints


async def test_rtl_end_action(tmp_path: Path) -> None:
    r = rig(tmp_path)
    assert (await r.daemon.on_survey(request(end_action="rtl"))).accepted
    await r.finished()
    assert r.states[-2:] == ["FINISHING", "IDLE"] and r.daemon.last_error is None
    assert r.vehicle.mode is FlightMode.RETURN_TO_LAUNCH
    assert any(e.message == "end action rtl done" for e in r.bus.events)


class _RtlRefused(FakeVehicle):
    async def rtl(self) -> None:
        raise CommandRefused("rtl", "DENIED", "no home position")


async def test_a_failed_end_action_falls_back_to_hold(tmp_path: Path) -> None:
    clock = VirtualClock()
    r = rig(tmp_path, clock=clock, vehicle_fake=ground_vehicle(clock, _RtlRefused))
    assert (await r.daemon.on_survey(request(end_action="rtl"))).accepted
    await r.finished()
    message = "end action rtl failed: rtl refused: DENIED (no home position)"
    assert r.daemon.last_error == message
    assert message in _errors(r)
    assert any(e.message == "HOLD commanded after the failed end action" for e in r.bus.events)
    assert r.vehicle.mode is FlightMode.HOLD and r.vehicle.in_air
    assert r.bus.statuses[-1].last_error == message


async def test_an_internal_error_in_flight_ends_in_hold_and_the_end_action(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    async def broken(self: SurveyRun, outcome: object) -> None:
        raise ZeroDivisionError("a bug in the verdict")

    monkeypatch.setattr(SurveyRun, "_judge", broken)
    r = rig(tmp_path)
    assert (await r.daemon.on_survey(request(end_action="land"))).accepted
    await r.finished()
    assert r.daemon.last_error == "internal error: a bug in the verdict"
    assert r.states[-3:] == ["SURVEY", "ABORTING", "IDLE"]
    assert any(e.message == "HOLD commanded" for e in r.bus.events)
    assert r.vehicle.mode is FlightMode.LAND and not r.vehicle.in_air


async def test_an_internal_error_on_the_ground_ends_the_mission_without_arming(
    tmp_path: Path,
) -> None:
    async def malformed(job: PlanningJob, time_limit_s: float) -> dict[str, Any]:
        return {"duration_s": 1.0}  # no pieces, no start: the planner broke its contract

    r = rig(tmp_path, planner=malformed)
    assert (await r.daemon.on_survey(request())).accepted
    await r.finished()
    assert r.daemon.last_error is not None and r.daemon.last_error.startswith("internal error:")
    assert r.states == ["PLANNING", "IDLE"] and not r.vehicle.armed


async def test_a_recorder_that_cannot_start_is_said_and_the_mission_flies(tmp_path: Path) -> None:
    r = rig(tmp_path)

    def full_disk(mission_id: str, metadata: Any) -> MemoryRecorder:
        raise OSError(28, "No space left on device")

    r.daemon.recorder_factory = full_disk
    assert (await r.daemon.on_survey(request())).accepted
    await r.finished()
    assert "recording could not start: [Errno 28] No space left on device" in _errors(r)
    assert r.states[-2:] == ["FINISHING", "IDLE"]
    assert r.bus.statuses[-1].recording is None


class _UnclosableRecorder(MemoryRecorder):
    def close(self) -> RecordingSummary:
        raise OSError(5, "Input/output error")


async def test_a_recorder_that_cannot_close_is_said_and_the_daemon_is_idle(
    tmp_path: Path,
) -> None:
    r = rig(tmp_path)
    r.daemon.recorder_factory = lambda mission_id, metadata: _UnclosableRecorder()
    assert (await r.daemon.on_survey(request())).accepted
    await r.finished()
    assert "recording could not be closed: [Errno 5] Input/output error" in _errors(r)
    assert r.daemon.state is S.IDLE and r.daemon.mission is not None
    assert r.daemon.mission.recorder is None  # let go of, never written to again


async def test_preflight_refuses_a_battery_that_cannot_fly_the_plan(tmp_path: Path) -> None:
    r = rig(tmp_path, battery={"endurance_s": 40.0})
    assert (await r.daemon.on_survey(request())).accepted
    await r.finished()
    assert r.states == ["PLANNING", "READY", "PREFLIGHT", "REJECTED", "IDLE"]
    assert r.daemon.last_error is not None
    assert "battery 90 % cannot fly the planned" in r.daemon.last_error
    assert "plus the 25 % reserve" in r.daemon.last_error
    assert not r.vehicle.armed


async def test_preflight_refuses_a_path_beyond_the_geofence(tmp_path: Path) -> None:
    """The request is inside the fence; the plan is not (it starts from a detour 20 m out
    and 1 m up): the path check, not the request's, refuses it with every failure."""

    async def detour(job: PlanningJob, time_limit_s: float) -> dict[str, Any]:
        return rest_to_rest_plan(dataclasses.replace(job, start_position_ned=[-20.0, 0.0, -1.0]))

    r = rig(tmp_path, planner=detour, geofence={"max_distance_m": 19.0, "min_altitude_m": 2.0})
    assert (await r.daemon.on_survey(request())).accepted
    await r.finished()
    assert r.daemon.last_error is not None
    assert "plan descends to 1.0 m, below geofence.min_altitude_m = 2 m" in r.daemon.last_error
    assert "plan reaches 20 m from home, beyond geofence.max_distance_m = 19 m" in (
        r.daemon.last_error
    )
    assert r.states[-2:] == ["REJECTED", "IDLE"] and not r.vehicle.armed


async def test_shutdown_mid_survey_ends_in_the_shutdown_action(tmp_path: Path) -> None:
    r = rig(tmp_path, mission={"shutdown_action": "hold"})
    assert (await r.daemon.on_survey(request(end_action="land"))).accepted
    await _tracking(r)
    await r.daemon.shutdown()
    task = r.daemon._mission_task
    assert task is not None and task.done() and task.exception() is None
    assert r.daemon.last_error == "daemon stopping (SIGTERM)"
    assert r.states[-3:] == ["SURVEY", "ABORTING", "IDLE"]
    assert r.vehicle.hold_commands and r.vehicle.mode is FlightMode.HOLD and r.vehicle.in_air
    assert r.daemon.mission is not None and r.daemon.mission.recorder is None  # closed


async def test_telemetry_pumps_feed_the_recording_and_the_ground_with_the_home(
    tmp_path: Path,
) -> None:
    r = rig(tmp_path)
    r.vehicle.home_lla = (47.397742, 8.545594, 488.0)
    assert (await r.daemon.on_survey(request())).accepted
    pumps = asyncio.get_running_loop().create_task(r.daemon.pump_telemetry())
    await r.finished()
    pumps.cancel()
    await asyncio.wait({pumps})
    assert r.bus.telemetry and all(t.latitude_deg is not None for t in r.bus.telemetry)
    assert r.bus.telemetry[-1].flight_mode == "HOLD"
    topics = {topic for topic, _m, _t in r.recorders[0].messages}
    assert {
        "/telemetry/position_velocity_ned",
        "/pose",
        "/location",
        "/telemetry/attitude",
        "/telemetry/flight_mode",
    } <= topics
    # the request was resolved about the autopilot's home, so the one record carries it
    (viewpoints,) = r.recorders[0].topic("/survey/viewpoints")
    assert viewpoints.home_lat_deg == 47.397742  # type: ignore[attr-defined]


class _Px4Disarmed(FakeVehicle):
    """PX4 on the ground after its failsafe landed the vehicle out of OFFBOARD: back in
    OFFBOARD (Commander's onDisarm), where arming is refused without a setpoint stream;
    HOLD arms."""

    armed_in: tuple[FlightMode, ...] = ()

    async def arm(self) -> None:
        if self.mode is not FlightMode.HOLD:
            raise ArmRefused(f"arm refused: TEMPORARILY_REJECTED (in {self.mode.value})")
        await super().arm()
        self.armed_in = (*self.armed_in, self.mode)


async def test_a_second_mission_after_a_failsafe_landing_holds_before_arming(
    tmp_path: Path,
) -> None:
    clock = VirtualClock()
    vehicle = ground_vehicle(clock, _Px4Disarmed, mode=FlightMode.OFFBOARD)
    r = rig(tmp_path, clock=clock, vehicle_fake=vehicle)
    assert (await r.daemon.on_survey(request(end_action="hold"))).accepted
    await r.finished()
    assert r.states == SURVEY_PATH, r.daemon.last_error
    assert r.daemon.last_error is None
    assert isinstance(vehicle, _Px4Disarmed) and vehicle.armed_in == (FlightMode.HOLD,)
    assert any(
        e.message == "HOLD commanded before arming (the mode was OFFBOARD)" for e in r.bus.events
    )
