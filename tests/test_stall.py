"""The daemon's own stall (issue 10, item 4): a frozen loop is handled like a lost link.

A companion computer that was SIGSTOPped, throttled or swapping wakes up with its deadlines
long past. The streamer must stop for good on that wake-up, command HOLD, and name the
stall and its length; the daemon's tracking-error watch must not get there first with a
misleading reason. The rule and the streamer run on the injected clock; the daemon test
freezes its real event loop.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

from daemon_harness import request_json
from test_daemon_unit import _daemon, _run_to_end
from test_streamer import PERIOD, LineTrajectory, _setup

from onboard.mission.states import MissionState
from onboard.mission.survey_run import SurveyRun
from onboard.testing.fake_vehicle import FakeVehicle
from onboard.vehicle.clock import MonotonicClock
from onboard.vehicle.protocol import FlightMode
from onboard.vehicle.streamer import (
    DeadlineGrid,
    SetpointStreamer,
    StopReason,
    StopRules,
    check_stall,
)

# -- the rule --------------------------------------------------------------------------


def test_stall_rule_fires_at_half_a_second_of_missed_deadlines_and_names_the_length() -> None:
    grid = DeadlineGrid(t0=100.0, period=PERIOD)
    rules = StopRules(stall_timeout_s=0.5)
    due = grid.deadline(10)
    last_tick = grid.deadline(9)
    # ordinary lateness and a skipped handful of deadlines are not a stall
    assert check_stall(grid, 10, due + 0.003, last_tick, rules) is None
    assert check_stall(grid, 10, due + 0.117, last_tick, rules) is None
    assert check_stall(grid, 10, due + 0.499, last_tick, rules) is None
    verdict = check_stall(grid, 10, due + 0.5, last_tick, rules)
    assert verdict is not None and verdict[0] is StopReason.LOOP_STALLED
    # frozen for 2 s: the length is the time the loop did not run (PX4 went without a setpoint)
    verdict = check_stall(grid, 10, due + 1.99, last_tick, rules)
    assert verdict is not None
    assert verdict[1].startswith("setpoint loop stalled 2.01 s"), verdict[1]
    assert "limit 0.5 s" in verdict[1]
    assert grid.lateness(10, due - 0.01) < 0.0


def test_stall_limit_is_a_rule_setting() -> None:
    grid = DeadlineGrid(t0=0.0, period=PERIOD)
    assert check_stall(grid, 1, 0.02 + 0.6, 0.0, StopRules(stall_timeout_s=1.0)) is None
    assert check_stall(grid, 1, 0.02 + 0.6, 0.0, StopRules(stall_timeout_s=0.25)) is not None


# -- the streamer on the injected clock ------------------------------------------------


def _freeze(clock: object, vehicle: FakeVehicle, seconds: float) -> None:
    """The process stops: nothing of ours runs, telemetry piles up unread (the snapshot goes
    stale), and PX4 fails safe to POSCTL a second in (COM_OF_LOSS_T)."""
    vehicle.drop_link()
    clock.advance(1.0)  # type: ignore[attr-defined]
    vehicle.set_mode(FlightMode.POSCTL)
    clock.advance(seconds - 1.0)  # type: ignore[attr-defined]


async def test_a_frozen_loop_stops_for_good_holds_and_names_the_stall() -> None:
    clock, vehicle, streamer, records = _setup(hold_retry_s=0.1)
    t_freeze = clock.monotonic() + 3.0 + 0.007  # mid-sleep, as a SIGSTOP lands
    clock.call_at(t_freeze, lambda: _freeze(clock, vehicle, 2.0))
    # telemetry flows again a moment after the resume (MAVSDK drains its socket)
    clock.call_at(t_freeze + 2.0 + 0.05, vehicle.restore_link)
    stops: list[tuple[StopReason, str]] = []
    streamer._on_stop = lambda reason, detail: stops.append((reason, detail))
    result = await streamer.run(LineTrajectory(duration=20.0))
    # the stall, not the stale telemetry nor PX4's failsafe mode, is the reason
    assert result.reason is StopReason.LOOP_STALLED, result.detail
    assert [reason for reason, _ in stops] == [StopReason.LOOP_STALLED]
    assert result.detail.startswith("setpoint loop stalled 2.0"), result.detail
    length = float(result.detail.split()[3])
    assert 2.0 <= length <= 2.0 + PERIOD
    # stopped on the first wake-up after the resume, and nothing was sent after the freeze
    assert t_freeze + 2.0 <= result.stopped_at_s <= t_freeze + 2.0 + PERIOD
    assert max(s.time_s for s in vehicle.setpoints) < t_freeze
    assert all(r.sent_monotonic_s < t_freeze for r in records)
    # HOLD is commanded (a stall is ours, not a pilot's: it is not left to the failsafe)
    assert result.hold.commanded and result.hold.acked
    assert vehicle.hold_commands and vehicle.hold_commands[0] >= t_freeze + 2.0
    assert vehicle.mode is FlightMode.HOLD
    assert not streamer.stalled()


async def test_a_stall_during_the_preroll_never_starts_offboard() -> None:
    clock, vehicle, streamer, _records = _setup(preroll_s=1.2)
    t_freeze = clock.monotonic() + 0.5
    clock.call_at(t_freeze, lambda: clock.advance(0.8))
    result = await streamer.run(LineTrajectory())
    assert result.reason is StopReason.LOOP_STALLED
    assert not vehicle.offboard_starts and not streamer.tracking_started.is_set()
    assert result.hold.acked


async def test_stalled_reports_a_loop_past_its_deadline_until_it_stops() -> None:
    clock, _vehicle, streamer, _records = _setup()
    seen: list[tuple[float, bool]] = []

    def look() -> None:
        # inside the freeze: the loop is 0.6 s past the deadline it sleeps for
        seen.append((clock.monotonic(), streamer.stalled()))

    t_freeze = clock.monotonic() + 2.0 + 0.001
    clock.call_at(t_freeze, lambda: clock.advance(1.0))
    clock.call_at(t_freeze + 0.6, look)
    clock.call_at(t_freeze - 0.5, look)
    result = await streamer.run(LineTrajectory(duration=5.0))
    assert result.reason is StopReason.LOOP_STALLED
    assert [s for _, s in sorted(seen)] == [False, True]
    assert not streamer.stalled()


# -- the daemon: the abort path, recorded, and no pre-emption by the tracking watch ----------


async def test_daemon_freeze_aborts_on_the_stall_not_on_a_tracking_error(tmp_path: Path) -> None:
    # A tight tracking limit: after the freeze the plan is metres ahead of the vehicle, so a
    # watch that judged the stale state first would abort on "tracking error".
    daemon, vehicle, bus = _daemon(
        tmp_path, vehicle={"takeoff_altitude_m": 5.0, "max_tracking_error_m": 1.0}
    )
    reply = await daemon.on_survey(request_json(end_action="hold").encode())
    assert reply.accepted
    while daemon.streamer is None or not daemon.streamer.tracking_started.is_set():
        assert daemon.state not in (MissionState.IDLE, MissionState.REJECTED), daemon.last_error
        await asyncio.sleep(0.01)
    await asyncio.sleep(1.5)
    streamer = daemon.streamer
    sent_before = len(vehicle.setpoints)
    frozen_at = time.monotonic()
    time.sleep(1.2)  # the whole event loop is frozen, as under SIGSTOP
    await _run_to_end(daemon)
    assert streamer.stop_reason is StopReason.LOOP_STALLED, streamer.stop_detail
    assert daemon.last_error is not None
    assert daemon.last_error.startswith("survey stopped: setpoint loop stalled "), daemon.last_error
    assert float(daemon.last_error.split()[5]) >= 1.2, daemon.last_error
    assert "tracking error" not in daemon.last_error
    aborting = [t for t in daemon.transitions if t.to_state == "ABORTING"]
    assert len(aborting) == 1 and "setpoint loop stalled" in aborting[0].reason
    assert any(e.data and e.data.get("reason") == "loop_stalled" for e in bus.events)
    assert not any("tracking error" in e.message for e in bus.events)
    # the ground hears of the stop at once, before the HOLD and the abort
    (stopped,) = [e for e in bus.events if e.message.startswith("setpoint stream stopped: ")]
    assert stopped.message.startswith("setpoint stream stopped: loop_stalled (setpoint loop")
    assert stopped.kind == "warning" and stopped.time <= aborting[0].time
    # no setpoint after the freeze, and HOLD was commanded after it
    assert len(vehicle.setpoints) == sent_before
    assert all(s.time_s < frozen_at for s in vehicle.setpoints)
    assert vehicle.hold_commands and vehicle.hold_commands[0] >= frozen_at + 1.2
    assert vehicle.mode is FlightMode.HOLD


async def test_the_tracking_watch_defers_to_a_stalled_loop(tmp_path: Path) -> None:
    """Which task runs first after a freeze is the event loop's timer order; here the watch
    is made to look while the loop is still asleep past its deadline, every time."""
    daemon, vehicle, _bus = _daemon(
        tmp_path, vehicle={"takeoff_altitude_m": 5.0, "max_tracking_error_m": 1.0}
    )
    assert (await daemon.on_survey(request_json(start=False).encode())).accepted
    while daemon.state != MissionState.READY:
        assert daemon.state is not MissionState.REJECTED, daemon.last_error
        await asyncio.sleep(0.01)
    mission = daemon.mission
    assert mission is not None
    streamer = SetpointStreamer(vehicle, clock=MonotonicClock())
    streamer.tracking_origin_s = time.monotonic() - 5.0  # the plan is 10 m ahead
    streamer._due_s = time.monotonic() - 2.0  # the loop has not run for 2 s
    trajectory = LineTrajectory(start=vehicle.position, speed=2.0, duration=20.0)
    watch = asyncio.ensure_future(SurveyRun(daemon, mission, trajectory, []).watch(streamer))  # type: ignore[arg-type]
    await asyncio.sleep(0.35)
    assert not watch.done() and not mission.abort_requested.is_set(), mission.abort_reason
    streamer._due_s = time.monotonic()  # the loop runs again, still 10 m behind the plan
    await asyncio.wait_for(watch, timeout=2.0)
    assert mission.abort_reason.startswith("tracking error 1"), mission.abort_reason
    await _run_to_end(daemon)


async def test_the_tracking_watch_does_not_judge_late_telemetry(tmp_path: Path) -> None:
    """A link dropping: the last position stays where the vehicle was, the plan runs on.
    Until the silence rule rules, that is no tracking error; fresh positions are judged."""
    daemon, vehicle, _bus = _daemon(
        tmp_path, vehicle={"takeoff_altitude_m": 5.0, "max_tracking_error_m": 1.0}
    )
    assert (await daemon.on_survey(request_json(start=False).encode())).accepted
    while daemon.state != MissionState.READY:
        assert daemon.state is not MissionState.REJECTED, daemon.last_error
        await asyncio.sleep(0.01)
    mission = daemon.mission
    assert mission is not None
    streamer = SetpointStreamer(vehicle, clock=MonotonicClock())
    trajectory = LineTrajectory(start=vehicle.position, speed=2.0, duration=20.0)
    streamer.tracking_origin_s = time.monotonic()  # the vehicle is on the plan's start
    vehicle.drop_link()  # its last position is from now
    watch = asyncio.ensure_future(SurveyRun(daemon, mission, trajectory, []).watch(streamer))  # type: ignore[arg-type]
    await asyncio.sleep(1.0)  # the plan is 2 m ahead of the last position, 1 s old
    assert not watch.done() and not mission.abort_requested.is_set(), mission.abort_reason
    vehicle.restore_link()  # fresh positions: the vehicle really is 2 m behind
    await asyncio.wait_for(watch, timeout=2.0)
    assert mission.abort_reason.startswith("tracking error 2."), mission.abort_reason
    await _run_to_end(daemon)


async def test_daemon_short_hiccup_flies_on(tmp_path: Path) -> None:
    daemon, vehicle, _bus = _daemon(tmp_path)
    reply = await daemon.on_survey(request_json(end_action="hold").encode())
    assert reply.accepted
    while daemon.streamer is None or not daemon.streamer.tracking_started.is_set():
        assert daemon.state not in (MissionState.IDLE, MissionState.REJECTED), daemon.last_error
        await asyncio.sleep(0.01)
    streamer = daemon.streamer
    await asyncio.sleep(0.5)
    time.sleep(0.2)  # skipped deadlines, no stall
    await _run_to_end(daemon)
    assert streamer.stop_reason is StopReason.COMPLETED, streamer.stop_detail
    assert vehicle.mode is FlightMode.HOLD
