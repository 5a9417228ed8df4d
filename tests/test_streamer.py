"""The setpoint streamer's timing and stop rules, on an injected clock and a scripted vehicle."""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass

import numpy as np
import pytest

from onboard.testing.fake_vehicle import FakeVehicle
from onboard.vehicle.clock import ManualClock
from onboard.vehicle.protocol import FlightMode, SetpointError, TelemetrySnapshot
from onboard.vehicle.streamer import (
    DeadlineGrid,
    OffboardWatch,
    SetpointStreamer,
    StopReason,
    StopRules,
    StreamedSetpoint,
    StreamerError,
    check_stop,
    period_stats,
)

PERIOD = 0.02


@dataclass(frozen=True)
class _Sample:
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    acceleration: tuple[float, float, float]


@dataclass(frozen=True)
class LineTrajectory:
    """Constant velocity north from ``start``; enough to check what was sampled when."""

    start: tuple[float, float, float] = (0.0, 0.0, -10.0)
    speed: float = 2.0
    duration: float = 3.0

    def sample(self, t: float) -> _Sample:
        t = min(max(t, 0.0), self.duration)
        n = self.start[0] + self.speed * t
        return _Sample((n, self.start[1], self.start[2]), (self.speed, 0.0, 0.0), (0.0, 0.0, 0.0))


# -- pure pieces ----------------------------------------------------------------------


def test_grid_keeps_deadlines_absolute_and_skips_instead_of_bursting() -> None:
    grid = DeadlineGrid(t0=100.0, period=PERIOD)
    assert grid.deadline(50) == pytest.approx(101.0)
    # late by less than a period: keep the deadline
    assert grid.catch_up(10, 100.2 + 0.015) == (10, 0)
    # late by 3.5 periods: deadlines 10..13 dropped, wait for 14 (the next in the future)
    k, missed = grid.catch_up(10, 100.2 + 3.5 * PERIOD)
    assert (k, missed) == (14, 4)
    assert grid.deadline(k - 1) <= 100.2 + 3.5 * PERIOD < grid.deadline(k)


def test_period_stats_percentiles_and_gaps() -> None:
    times = [i * PERIOD for i in range(101)]
    times[50:] = [t + 0.05 for t in times[50:]]  # one 70 ms gap
    stats = period_stats(times, PERIOD, missed_deadlines=2)
    assert stats.sent == 101
    assert stats.p50_s == pytest.approx(PERIOD)
    assert stats.max_s == pytest.approx(0.07)
    assert stats.gaps == 1
    assert stats.missed_deadlines == 2


def _snap(mode: FlightMode, last: float, mode_time: float = 0.0) -> TelemetrySnapshot:
    return TelemetrySnapshot(flight_mode=mode, flight_mode_time_s=mode_time, last_telemetry_s=last)


def test_stop_rules() -> None:
    rules = StopRules(telemetry_timeout_s=0.5, offboard_confirm_timeout_s=3.0)
    watch = OffboardWatch(initial_mode=FlightMode.HOLD)
    assert check_stop(_snap(FlightMode.HOLD, 10.0), 10.4, watch, rules) is None
    verdict = check_stop(_snap(FlightMode.HOLD, 10.0), 10.51, watch, rules)
    assert verdict is not None and verdict[0] is StopReason.TELEMETRY_SILENT
    # a pilot switching mode during the pre-roll is a take-over
    verdict = check_stop(_snap(FlightMode.POSCTL, 10.0), 10.1, watch, rules)
    assert verdict is not None and verdict[0] is StopReason.MODE_LEFT_OFFBOARD
    # OFFBOARD seen while our start is in flight is no take-over
    watch.start_requested = True
    assert check_stop(_snap(FlightMode.OFFBOARD, 10.0), 10.1, watch, rules) is None
    # after the ack, stale HOLD heartbeats are tolerated until the confirm timeout
    watch.ack_time_s = 10.0
    assert check_stop(_snap(FlightMode.HOLD, 11.0, mode_time=5.0), 11.0, watch, rules) is None
    verdict = check_stop(_snap(FlightMode.HOLD, 13.1, mode_time=5.0), 13.1, watch, rules)
    assert verdict is not None and verdict[0] is StopReason.MODE_LEFT_OFFBOARD
    # a change to a third mode after the ack stops at once
    verdict = check_stop(_snap(FlightMode.POSCTL, 10.5, mode_time=10.4), 10.5, watch, rules)
    assert verdict is not None and verdict[0] is StopReason.MODE_LEFT_OFFBOARD
    # confirmed OFFBOARD, then any other mode stops
    assert check_stop(_snap(FlightMode.OFFBOARD, 10.5, 10.3), 10.5, watch, rules) is None
    assert watch.confirmed
    verdict = check_stop(_snap(FlightMode.HOLD, 11.0, 10.9), 11.0, watch, rules)
    assert verdict is not None and verdict[0] is StopReason.MODE_LEFT_OFFBOARD


# -- the loop ------------------------------------------------------------------------


def _setup(
    **kwargs: object,
) -> tuple[ManualClock, FakeVehicle, SetpointStreamer, list[StreamedSetpoint]]:
    clock = ManualClock()
    vehicle = FakeVehicle(clock)
    records: list[StreamedSetpoint] = []
    streamer = SetpointStreamer(vehicle, clock=clock, on_setpoint=records.append, **kwargs)  # type: ignore[arg-type]
    return clock, vehicle, streamer, records


async def test_completes_on_absolute_deadlines_with_preroll() -> None:
    clock, vehicle, streamer, records = _setup(preroll_s=1.2)
    t_begin = clock.monotonic()
    result = await streamer.run(LineTrajectory())
    assert result.reason is StopReason.COMPLETED
    assert result.hold.commanded and result.hold.acked
    # pre-roll: only sample(0) until offboard.start(), and more than a second of it
    assert len(vehicle.offboard_starts) == 1
    preroll = [r for r in records if r.phase == "preroll"]
    assert all(r.position == (0.0, 0.0, -10.0) and r.t_traj == 0.0 for r in preroll)
    assert vehicle.offboard_starts[0] - preroll[0].sent_monotonic_s >= 1.2 - 1e-9
    # every send on the absolute grid: no drift
    for r in records:
        k = round((r.sent_monotonic_s - t_begin) / PERIOD)
        assert r.sent_monotonic_s == pytest.approx(t_begin + k * PERIOD, abs=1e-9)
    track = [r for r in records if r.phase == "track"]
    assert track[0].t_traj == 0.0
    assert track[-1].t_traj == pytest.approx(3.0)
    assert np.allclose(np.diff([r.t_traj for r in track]), PERIOD)
    assert result.stats.gaps == 0 and result.stats.missed_deadlines == 0
    assert result.stats.p99_s == pytest.approx(PERIOD)
    assert len(records) == len(vehicle.setpoints) == streamer.sent
    assert vehicle.hold_commands, "HOLD commanded at the end of the trajectory"


async def test_a_stall_skips_deadlines_without_a_burst() -> None:
    clock, _vehicle, streamer, records = _setup()
    t_begin = clock.monotonic()
    clock.call_at(t_begin + 2.0 + 0.001, lambda: clock.advance(0.117))  # the loop stalls
    result = await streamer.run(LineTrajectory(duration=3.0))
    assert result.reason is StopReason.COMPLETED
    assert result.stats.missed_deadlines == 5
    assert result.stats.longest_skip == 5, "the hole is one run of 5 skipped setpoints"
    intervals = np.diff([r.sent_monotonic_s for r in records])
    assert intervals.min() >= PERIOD - 1e-9, "never two setpoints in one period"
    assert result.stats.gaps == 1
    # back on the grid after the stall
    for r in records:
        k = (r.sent_monotonic_s - t_begin) / PERIOD
        assert abs(k - round(k)) < 1e-6


async def test_a_send_held_up_in_the_link_counts_as_late_and_the_hole_as_skipped() -> None:
    clock, vehicle, streamer, records = _setup()
    held = {"done": False}
    send = vehicle.send_setpoint

    async def slow_once(*args: object) -> None:
        await send(*args)  # type: ignore[arg-type]
        if not held["done"] and clock.monotonic() - t_begin > 2.0:
            held["done"] = True
            clock.advance(0.118)  # the link kept this setpoint for 118 ms

    vehicle.send_setpoint = slow_once  # type: ignore[method-assign]
    t_begin = clock.monotonic()
    result = await streamer.run(LineTrajectory(duration=3.0))
    assert result.reason is StopReason.COMPLETED
    late = [r for r in records if r.sent_monotonic_s - r.deadline_s > 0.1]
    assert len(late) == 1, "the held setpoint is timed when the link let it go"
    assert result.stats.max_lateness_s == pytest.approx(0.118, abs=1e-6)
    # deadlines passed by more than a period while it was held are skipped, in one run
    assert result.stats.missed_deadlines == 5
    assert result.stats.longest_skip == 5
    assert result.stats.gaps == 1


async def test_pilot_takeover_stops_at_once_and_leaves_the_pilot_alone() -> None:
    clock, vehicle, streamer, _records = _setup()
    t_switch = clock.monotonic() + 2.5
    clock.call_at(t_switch, lambda: vehicle.set_mode(FlightMode.POSCTL))
    result = await streamer.run(LineTrajectory(duration=10.0))
    assert result.reason is StopReason.MODE_LEFT_OFFBOARD
    assert result.stopped_at_s - t_switch <= PERIOD + 1e-9
    assert max(s.time_s for s in vehicle.setpoints) <= t_switch
    assert not result.hold.commanded and not vehicle.hold_attempts
    assert vehicle.releases and vehicle.releases[0] >= result.stopped_at_s
    assert vehicle.mode is FlightMode.POSCTL
    with pytest.raises(StreamerError):
        await streamer.run(LineTrajectory())
    assert max(s.time_s for s in vehicle.setpoints) <= t_switch


async def test_mode_left_can_be_told_to_hold() -> None:
    clock, vehicle, streamer, _ = _setup(hold_on_mode_left=True)
    clock.call_at(clock.monotonic() + 2.5, lambda: vehicle.set_mode(FlightMode.POSCTL))
    result = await streamer.run(LineTrajectory(duration=10.0))
    assert result.reason is StopReason.MODE_LEFT_OFFBOARD
    assert result.hold.acked and vehicle.mode is FlightMode.HOLD


async def test_silent_telemetry_stops_for_good_and_holds_when_the_link_is_back() -> None:
    clock, vehicle, streamer, _ = _setup(hold_retry_s=0.25)
    t_drop = clock.monotonic() + 3.0
    clock.call_at(t_drop, vehicle.drop_link)
    clock.call_at(t_drop + 2.0, vehicle.restore_link)
    stops: list[StopReason] = []
    streamer._on_stop = lambda reason, _detail: stops.append(reason)
    result = await streamer.run(LineTrajectory(duration=20.0))
    assert result.reason is StopReason.TELEMETRY_SILENT
    assert stops == [StopReason.TELEMETRY_SILENT]
    assert t_drop + 0.5 < result.stopped_at_s <= t_drop + 0.5 + 2 * PERIOD
    last_sent = max(s.time_s for s in vehicle.setpoints)
    assert last_sent < result.stopped_at_s
    assert result.hold.acked and result.hold.attempts >= 2
    assert result.hold.acked_at_s is not None and result.hold.acked_at_s >= t_drop + 2.0
    assert vehicle.hold_commands[0] >= t_drop + 2.0 and vehicle.mode is FlightMode.HOLD
    # the stream never resumed once the link came back
    assert all(s.time_s <= last_sent for s in vehicle.setpoints)


async def test_abort_holds() -> None:
    clock, vehicle, streamer, _ = _setup()
    clock.call_at(clock.monotonic() + 2.0, lambda: streamer.abort("tracking error 9 m"))
    result = await streamer.run(LineTrajectory(duration=10.0))
    assert result.reason is StopReason.ABORTED and "tracking" in result.detail
    assert result.hold.acked and vehicle.mode is FlightMode.HOLD


async def test_offboard_refused_never_tracks() -> None:
    _clock, vehicle, streamer, records = _setup()
    vehicle.refuse_offboard = True
    result = await streamer.run(LineTrajectory())
    assert result.reason is StopReason.ERROR and "COMMAND_DENIED" in result.detail
    assert all(r.phase == "preroll" for r in records)
    assert not streamer.tracking_started.is_set()
    assert result.hold.acked  # MAVSDK's own resending is stopped by offboard.stop()


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"position": (5.0, 0.0, -10.0)}, "from the vehicle"),
        ({"in_air": False}, "in the air"),
        ({"mode": FlightMode.POSCTL}, "pilot"),
        ({"armed": False}, "armed"),
    ],
)
async def test_refuses_to_start_and_sends_nothing(change: dict[str, object], message: str) -> None:
    _clock, vehicle, streamer, records = _setup()
    for key, value in change.items():
        setattr(vehicle, key, value)
    with pytest.raises(StreamerError, match=message):
        await streamer.run(LineTrajectory())
    assert not vehicle.setpoints and not records


def test_bad_settings_are_named() -> None:
    clock = ManualClock()
    with pytest.raises(ValueError, match="preroll_s"):
        SetpointStreamer(FakeVehicle(clock), clock=clock, preroll_s=0.5)
    with pytest.raises(ValueError, match="rate_hz"):
        SetpointStreamer(FakeVehicle(clock), clock=clock, rate_hz=1.0)


async def test_flies_the_planners_trajectory_type() -> None:
    from onboard.planning.trajectory import PiecewiseThrustTrajectory

    trajectory = PiecewiseThrustTrajectory(
        start_position=np.array([0.0, 0.0, -10.0]),
        start_velocity=np.zeros(3),
        dt=np.array([1.0, 1.0]),
        thrust=np.array([[2.0, 0.0, -9.81], [-2.0, 0.0, -9.81]]),
        waypoint_piece_index=(1,),
    )
    _clock, _vehicle, streamer, records = _setup()
    result = await streamer.run(trajectory)
    assert result.reason is StopReason.COMPLETED
    last = records[-1]
    assert last.position == pytest.approx((2.0, 0.0, -10.0))
    mid = next(r for r in records if r.phase == "track" and math.isclose(r.t_traj, 0.5))
    assert mid.acceleration == pytest.approx((2.0, 0.0, 0.0))  # u + g


async def test_refuses_to_start_on_stale_telemetry_and_sends_nothing() -> None:
    clock, vehicle, streamer, records = _setup()
    vehicle.drop_link()
    clock.advance(0.6)  # telemetry_timeout_s is 0.5
    vehicle.restore_link()
    vehicle.telemetry_period_s = 1.0  # the next sample is not due yet: the latest is 0.6 s old
    with pytest.raises(StreamerError, match="no fresh telemetry"):
        await streamer.run(LineTrajectory())
    assert not vehicle.setpoints and not records and not vehicle.offboard_starts


async def test_cancelled_stops_for_good_and_commands_hold() -> None:
    """The task flying the streamer is cancelled (the mission's supervisor ends it): no
    setpoint after that, the stop latched as an abort, HOLD commanded, and the cancellation
    itself propagates."""
    clock, vehicle, streamer, _ = _setup()
    flight = asyncio.create_task(streamer.run(LineTrajectory(duration=10.0)))
    t_cancel = clock.monotonic() + 2.5
    clock.call_at(t_cancel, flight.cancel)
    with pytest.raises(asyncio.CancelledError):
        await flight
    assert streamer.stop_reason is StopReason.ABORTED and "cancelled" in streamer.stop_detail
    assert streamer.stopped.is_set()
    assert max(s.time_s for s in vehicle.setpoints) <= t_cancel
    assert vehicle.hold_commands and vehicle.hold_commands[0] >= t_cancel
    assert vehicle.mode is FlightMode.HOLD


async def test_a_send_failure_stops_and_holds() -> None:
    clock, vehicle, streamer, records = _setup()
    send = vehicle.send_setpoint
    t_fail = clock.monotonic() + 2.0
    attempts: list[float] = []

    async def failing(*args: object) -> None:
        attempts.append(clock.monotonic())
        if clock.monotonic() >= t_fail:
            raise SetpointError("setpoint not sent: CONNECTION_ERROR")
        await send(*args)  # type: ignore[arg-type]

    vehicle.send_setpoint = failing  # type: ignore[method-assign]
    result = await streamer.run(LineTrajectory(duration=10.0))
    assert result.reason is StopReason.ERROR
    assert "setpoint send failed" in result.detail and "CONNECTION_ERROR" in result.detail
    assert len([t for t in attempts if t >= t_fail]) == 1, "no send after the failure"
    assert all(r.sent_monotonic_s < t_fail for r in records)
    assert result.hold.commanded and result.hold.acked and vehicle.mode is FlightMode.HOLD


@dataclass(frozen=True)
class NanAfter(LineTrajectory):
    """The line, then NaN from ``bad_from_s`` on (a solver's garbage, a bad resample)."""

    bad_from_s: float = 1.0

    def sample(self, t: float) -> _Sample:
        if t >= self.bad_from_s:
            nan = (math.nan, math.nan, math.nan)
            return _Sample(nan, (self.speed, 0.0, 0.0), (0.0, 0.0, 0.0))
        return super().sample(t)


async def test_a_non_finite_sample_is_never_sent_and_stops_with_hold() -> None:
    _clock, vehicle, streamer, records = _setup()
    result = await streamer.run(NanAfter(duration=5.0, bad_from_s=1.0))
    assert result.reason is StopReason.ERROR
    assert "trajectory at t=1.000 s" in result.detail and "not finite" in result.detail
    assert records and all(math.isfinite(c) for r in records for c in r.position)
    assert max(r.t_traj for r in records) < 1.0
    assert all(math.isfinite(c) for s in vehicle.setpoints for c in s.position)
    assert result.hold.acked and vehicle.mode is FlightMode.HOLD


async def test_hold_never_acknowledged_gives_up_after_hold_timeout_and_says_so() -> None:
    """The link dies as the streamer is aborted: HOLD is retried every ``hold_retry_s``
    until ``hold_timeout_s``, then the result says it was commanded but never acked."""
    clock, vehicle, streamer, _ = _setup(hold_timeout_s=3.0, hold_retry_s=0.5)

    def link_dies_and_abort() -> None:
        vehicle.drop_link()
        streamer.abort("battery low")

    clock.call_at(clock.monotonic() + 2.5, link_dies_and_abort)
    result = await streamer.run(LineTrajectory(duration=10.0))
    assert result.reason is StopReason.ABORTED
    hold = result.hold
    assert hold.commanded and not hold.acked and hold.acked_at_s is None
    # each attempt waits vehicle.command_timeout_s (1 s), then 0.5 s before the next; no
    # attempt starts after hold_timeout_s: at 0, 1.5 and 3.0 s
    starts = [t - vehicle.hold_attempts[0] for t in vehicle.hold_attempts]
    assert hold.attempts == 3 and starts == pytest.approx([0.0, 1.5, 3.0])
    assert hold.last_error is not None and "no answer" in hold.last_error
    assert vehicle.hold_commands == []
    assert clock.monotonic() - result.stopped_at_s <= 3.0 + 1.0 + 1e-9
