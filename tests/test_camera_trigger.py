"""Camera triggers fired on position, backends and preflight, on an injected clock and a
scripted vehicle (``FakeVehicle`` moved the way PX4 moves: trailing its setpoints)."""

from __future__ import annotations

import asyncio
import bisect
import math
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

import pytest

from onboard.testing.fake_vehicle import FakeVehicle
from onboard.vehicle.camera import (
    MAV_CMD_DO_DIGICAM_CONTROL,
    MAV_CMD_IMAGE_START_CAPTURE,
    CameraPreflightError,
    CameraTrigger,
    MavlinkAutopilotBackend,
    MavlinkCameraBackend,
    NoCameraBackend,
    TriggerEvent,
    TriggerRules,
    make_backend,
    planned_viewpoints,
)
from onboard.vehicle.clock import ManualClock
from onboard.vehicle.protocol import CommandTimeout, FlightMode, TelemetrySnapshot, Vector3
from onboard.vehicle.streamer import SetpointStreamer, StopReason

Motion = Callable[[float], tuple[Vector3, Vector3]]


@dataclass(frozen=True)
class _Sample:
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    acceleration: tuple[float, float, float]


@dataclass(frozen=True)
class Line:
    duration: float = 6.0
    speed: float = 2.0

    def sample(self, t: float) -> _Sample:
        t = min(max(t, 0.0), self.duration)
        return _Sample((self.speed * t, 0.0, -10.0), (self.speed, 0.0, 0.0), (0.0, 0.0, 0.0))


@dataclass(frozen=True)
class StopAndGo:
    """North at 2 m/s, braking to rest at x = 5 m at t = 3 s, then on again (1 s ramps)."""

    duration: float = 6.0

    def sample(self, t: float) -> _Sample:
        t = min(max(t, 0.0), self.duration)
        if t <= 2.0:
            x, v = 2.0 * t, 2.0
        elif t <= 3.0:
            d = t - 2.0
            x, v = 4.0 + 2.0 * d - d * d, 2.0 - 2.0 * d
        elif t <= 4.0:
            d = t - 3.0
            x, v = 5.0 + d * d, 2.0 * d
        else:
            x, v = 6.0 + 2.0 * (t - 4.0), 2.0
        return _Sample((x, 0.0, -10.0), (v, 0.0, 0.0), (0.0, 0.0, 0.0))


class MovingVehicle(FakeVehicle):
    """The fake as PX4 looks to the trigger: 50 Hz position samples, each measured on a
    20 ms grid and arriving ``link_latency_s`` later. By default the vehicle is where its
    setpoint was ``lag_s`` ago, moving on at that setpoint's velocity (PX4 trailing the
    plan); ``motion`` scripts it instead. ``freeze_positions_at`` stops the position stream
    (other telemetry stays fresh) to make it stale."""

    def __init__(
        self,
        clock: ManualClock,
        *,
        lag_s: float = 0.3,
        link_latency_s: float = 0.01,
        motion: Motion | None = None,
        **kwargs: object,
    ) -> None:
        super().__init__(clock, track_setpoints=False, **kwargs)  # type: ignore[arg-type]
        self.lag_s = lag_s
        self.link_latency_s = link_latency_s
        self.motion = motion
        self.freeze_positions_at = math.inf

    def truth(self, t: float) -> tuple[Vector3, Vector3]:
        """Where the vehicle really is at monotonic ``t``, and its velocity."""
        if self.motion is not None:
            return self.motion(t)
        target = t - self.lag_s
        times = [s.time_s for s in self.setpoints]
        k = bisect.bisect_right(times, target) - 1
        if k < 0:
            return self.position, (0.0, 0.0, 0.0)
        sp = self.setpoints[k]
        dt = target - sp.time_s
        p = tuple(p + v * dt for p, v in zip(sp.position, sp.velocity, strict=True))
        return p, sp.velocity  # type: ignore[return-value]

    def _measured_at(self, now: float) -> float:
        period = self.telemetry_period_s
        measured = math.floor((now - self.link_latency_s) / period + 1e-9) * period
        return min(measured, self.freeze_positions_at)

    @property
    def telemetry(self) -> TelemetrySnapshot:
        now = self.clock.monotonic()
        seen = now if self.link_up else self._link_down_at  # type: ignore[attr-defined]
        measured = self._measured_at(seen)
        position, velocity = self.truth(measured)
        return TelemetrySnapshot(
            position_ned=position,
            velocity_ned=velocity,
            position_time_s=measured + self.link_latency_s,
            attitude_euler_deg=(0.0, 0.0, 0.0),
            flight_mode=self.mode,
            flight_mode_time_s=self.mode_time_s,
            armed=self.armed,
            in_air=self.in_air,
            battery_percent=self.battery_percent,
            relative_altitude_m=-position[2],
            last_telemetry_s=seen,
        )

    async def positions(self) -> AsyncIterator[TelemetrySnapshot]:
        period = self.telemetry_period_s
        while True:
            now = self.clock.monotonic()
            k = math.floor((now - self.link_latency_s) / period + 1e-9) + 1
            await self.clock.sleep_until(k * period + self.link_latency_s)
            if self.link_up:
                yield self.telemetry


@dataclass
class ScriptedClock:
    """A trajectory clock without a streamer: tracking starts at ``origin``."""

    origin: float
    tracking_started: asyncio.Event
    stopped: asyncio.Event
    stop_reason: object = None
    stop_detail: str = ""

    @property
    def tracking_origin_s(self) -> float:
        return self.origin

    @classmethod
    def started_at(cls, origin: float) -> ScriptedClock:
        started = asyncio.Event()
        started.set()
        return cls(origin, started, asyncio.Event())


def _along(event: TriggerEvent, position: Vector3) -> float:
    """The distance of ``position`` past the event's viewpoint along the planned velocity."""
    v = event.planned_velocity_ned
    speed = math.sqrt(sum(x * x for x in v))
    return (
        sum((p - q) * x for p, q, x in zip(position, event.viewpoint_ned, v, strict=True)) / speed
    )


async def _fly(
    clock: ManualClock, vehicle: FakeVehicle, camera: CameraTrigger, trajectory, times: list[float]
) -> tuple[StopReason, list[TriggerEvent], SetpointStreamer]:
    streamer = SetpointStreamer(vehicle, clock=clock)
    result, events = await asyncio.gather(
        streamer.run(trajectory), camera.run(streamer, planned_viewpoints(trajectory, times))
    )
    return result.reason, events, streamer


def _commands(vehicle: FakeVehicle) -> list[float]:
    return [c[0] for c in vehicle.commands if c[1] == MAV_CMD_DO_DIGICAM_CONTROL]


# -- when: on position ---------------------------------------------------------------------


async def test_pictures_are_taken_where_the_vehicle_crosses_each_viewpoint() -> None:
    """5 m/s, the vehicle 0.3 s behind its setpoints (the config guesses 0.25 s): every
    exposure within 0.1 m of its viewpoint's plane, where a picture fired at the planned
    time plus the configured lag would be 0.25 m early."""
    clock = ManualClock()
    vehicle = MovingVehicle(clock, lag_s=0.3, link_latency_s=0.01, params={"TRIG_MODE": 1})
    recorded: list[TriggerEvent] = []
    camera = CameraTrigger(
        vehicle,
        MavlinkAutopilotBackend(vehicle),
        rules=TriggerRules(latency_s=0.05, link_latency_s=0.01, tracking_lag_s=0.25),
        clock=clock,
        on_trigger=recorded.append,
    )
    await camera.preflight()
    line = Line(duration=6.0, speed=5.0)
    times = [1.0, 2.0, 3.0, 4.0]
    reason, events, streamer = await _fly(clock, vehicle, camera, line, times)

    assert reason is StopReason.COMPLETED
    assert [e.index for e in events] == [0, 1, 2, 3] == [e.index for e in recorded]
    assert all(e.fired_by == "crossing" and e.accepted is True for e in events)
    origin = streamer.tracking_origin_s
    assert origin is not None
    for event, t in zip(events, times, strict=True):
        assert event.viewpoint_ned == (5.0 * t, 0.0, -10.0)
        exposed_at = event.fired_monotonic_s + 0.05
        truth, _ = vehicle.truth(exposed_at)
        assert abs(_along(event, truth)) < 0.1, (event.index, _along(event, truth))
        # What the trigger recorded agrees with the truth, across the lane too.
        assert event.along_m == pytest.approx(_along(event, truth), abs=0.03)
        assert event.across_m == pytest.approx(0.0, abs=1e-9)
        assert event.t_exposure == pytest.approx(t + 0.3, abs=0.02)
        assert event.speed == pytest.approx(5.0)
        # The time-fired picture (planned + configured lag) would have been 0.25 m early.
        early, _ = vehicle.truth(origin + t + 0.25)
        assert _along(event, early) == pytest.approx(-0.25, abs=0.03)
    assert camera.measured_lag_s == pytest.approx(0.3, abs=0.02)
    assert events[0].lag_s == 0.25 and events[-1].lag_s == pytest.approx(0.3, abs=0.02)
    fired = _commands(vehicle)
    assert fired == sorted(fired) and len(fired) == 4
    assert all(
        p[4] == 1.0 and p[6] == 0.0 and target == 1
        for _, cmd, p, target in vehicle.commands
        if cmd == MAV_CMD_DO_DIGICAM_CONTROL
    )


async def test_a_stop_is_taken_at_the_closest_approach() -> None:
    clock = ManualClock()
    vehicle = MovingVehicle(clock, lag_s=0.3)
    camera = CameraTrigger(
        vehicle, NoCameraBackend(), clock=clock, rules=TriggerRules(link_latency_s=0.01)
    )
    plan = StopAndGo()
    times = [1.0, 3.0, 5.0]  # cruising, stopped at x = 5, cruising
    reason, events, _ = await _fly(clock, vehicle, camera, plan, times)

    assert reason is StopReason.COMPLETED
    assert [e.fired_by for e in events] == ["crossing", "closest_approach", "crossing"]
    stop = events[1]
    assert stop.planned_velocity_ned == (0.0, 0.0, 0.0)
    truth, velocity = vehicle.truth(stop.fired_monotonic_s + 0.05)
    assert math.dist(truth, (5.0, 0.0, -10.0)) < 0.05
    assert abs(velocity[0]) < 0.3  # taken at the halt, not on the way in or out
    assert stop.along_m == pytest.approx(truth[0] - 5.0, abs=0.03)  # along the way it came in


async def test_falls_back_to_planned_time_plus_the_measured_lag_when_positions_go_stale() -> None:
    clock = ManualClock()
    vehicle = MovingVehicle(clock, lag_s=0.4)
    camera = CameraTrigger(
        vehicle,
        NoCameraBackend(),
        clock=clock,
        rules=TriggerRules(latency_s=0.05, tracking_lag_s=0.25),
    )
    line = Line(duration=6.0, speed=3.0)
    streamer = SetpointStreamer(vehicle, clock=clock)

    async def freeze_positions() -> None:
        await streamer.tracking_started.wait()
        assert streamer.tracking_origin_s is not None
        vehicle.freeze_positions_at = streamer.tracking_origin_s + 2.6

    result, events, _ = await asyncio.gather(
        streamer.run(line),
        camera.run(streamer, planned_viewpoints(line, [1.0, 2.0, 3.5, 4.5])),
        freeze_positions(),
    )
    assert result.reason is StopReason.COMPLETED
    assert [e.fired_by for e in events] == ["crossing", "crossing", "planned_time", "planned_time"]
    for event in events[2:]:
        # planned + the lag measured by the two crossings (0.4 s, not the configured 0.25)
        assert event.lag_s == pytest.approx(0.4, abs=0.02)
        assert event.t_fire_actual == pytest.approx(
            event.t_viewpoint + event.lag_s - 0.05, abs=1e-3
        )
        assert "telemetry" in event.reason and "old" in event.reason


async def test_a_vehicle_that_does_not_come_is_pictured_at_planned_time() -> None:
    """Telemetry fresh, but the vehicle hovers where it is: no crossing can be predicted."""
    clock = ManualClock()
    vehicle = FakeVehicle(clock, track_setpoints=False)
    camera = CameraTrigger(
        vehicle, NoCameraBackend(), clock=clock, rules=TriggerRules(tracking_lag_s=0.25)
    )
    _, events, _ = await _fly(clock, vehicle, camera, Line(), [1.0, 2.0])
    assert [e.fired_by for e in events] == ["planned_time", "planned_time"]
    for event in events:
        assert event.t_fire_actual == pytest.approx(event.t_viewpoint + 0.2, abs=1e-3)
        assert "before the plane" in event.reason


def _line_at_2_m_s() -> tuple[ManualClock, float, Line, CameraTrigger]:
    """The vehicle flying an 8 s line at 2 m/s, 0.3 s behind its plan (which starts at
    ``origin``), and a trigger told that lag: the stage of the freeze tests."""
    clock = ManualClock()
    origin = clock.monotonic() + 0.5
    line = Line(duration=8.0, speed=2.0)

    def flying(t: float) -> tuple[Vector3, Vector3]:
        s = line.sample(t - origin - 0.3)
        return s.position, s.velocity

    vehicle = MovingVehicle(clock, motion=flying)
    camera = CameraTrigger(
        vehicle, NoCameraBackend(), clock=clock, rules=TriggerRules(tracking_lag_s=0.3)
    )
    return clock, origin, line, camera


async def test_after_a_freeze_passed_viewpoints_are_missed_never_fired_late_or_out_of_order() -> (
    None
):
    """The daemon frozen 2 s (SIGSTOP) while the vehicle flies on at 2 m/s: the viewpoints it
    passed meanwhile are recorded as missed with the reason; the rest fire in order."""
    clock, origin, line, camera = _line_at_2_m_s()
    clock.call_at(origin + 1.6, lambda: clock.advance(2.0))  # nothing runs until 3.6
    events = await camera.run(
        ScriptedClock.started_at(origin), planned_viewpoints(line, [1.0, 2.0, 3.0, 4.0, 5.0])
    )

    assert [e.index for e in events] == [0, 1, 2, 3, 4]
    assert [e.fired_by for e in events] == ["crossing", "missed", "missed", "crossing", "crossing"]
    for event in events[1:3]:
        assert event.accepted is False and "passed the viewpoint's plane" in event.reason
        assert event.t_fire_actual >= 3.6  # decided after the freeze, never fired
    fired = [e for e in events if not e.missed]
    assert all(abs(e.along_m) < 0.1 for e in fired)
    decided = [e.fired_monotonic_s for e in events]
    assert decided == sorted(decided)
    assert camera.stalls and camera.stalls[0][1] == pytest.approx(2.0, abs=0.05)


async def test_a_viewpoint_due_when_the_survey_stops_after_a_freeze_is_recorded_missed() -> None:
    """As on the simulator: the daemon frozen 2 s, and on the resume the survey is stopped
    (the stall, or the tracking error it caused) before the trigger could look again: the
    viewpoint that was due is recorded missed with both reasons; the next get no record."""
    clock, origin, line, camera = _line_at_2_m_s()
    source = ScriptedClock.started_at(origin)

    def stop() -> None:
        source.stop_reason, source.stop_detail = StopReason.ABORTED, "tracking error 14.1 m"
        source.stopped.set()

    clock.call_at(origin + 1.6, lambda: clock.advance(2.0))
    clock.call_at(origin + 3.62, stop)  # within the trigger's resynchronisation
    events = await camera.run(source, planned_viewpoints(line, [1.0, 2.0, 3.0, 4.0, 5.0]))

    assert [(e.index, e.fired_by) for e in events] == [(0, "crossing"), (1, "missed")]
    reason = events[1].reason
    assert "stalled 2.0" in reason and "survey stopped (tracking error 14.1 m)" in reason


async def test_a_later_viewpoint_never_fires_before_an_earlier_one() -> None:
    """Viewpoint 1's plane is 0.2 m *before* viewpoint 0's along the lane (a survey grid
    off the plan): it is taken right after viewpoint 0, never first."""
    clock = ManualClock()
    vehicle = MovingVehicle(clock, lag_s=0.2)
    camera = CameraTrigger(vehicle, MavlinkAutopilotBackend(vehicle), clock=clock)
    line = Line(duration=4.0, speed=2.0)
    viewpoints = planned_viewpoints(
        line, [1.0, 1.05, 2.0], [(2.0, 0.0, -10.0), (1.8, 0.5, -10.0), (4.0, 0.0, -10.0)]
    )
    streamer = SetpointStreamer(vehicle, clock=clock)
    _, events = await asyncio.gather(streamer.run(line), camera.run(streamer, viewpoints))
    assert [e.index for e in events] == [0, 1, 2]
    assert events[0].fired_monotonic_s <= events[1].fired_monotonic_s < events[2].fired_monotonic_s
    assert events[1].fired_by == "crossing" and 0.0 <= events[1].along_m <= 0.5
    assert events[1].across_m == pytest.approx(-0.5)  # left of the north-bound lane
    assert len(_commands(vehicle)) == 3


# -- feedback, stops, backends -------------------------------------------------------------


async def test_feedback_is_matched_to_the_oldest_unanswered_trigger() -> None:
    clock = ManualClock()
    vehicle = MovingVehicle(clock, params={"TRIG_MODE": 1})
    camera = CameraTrigger(vehicle, MavlinkAutopilotBackend(vehicle), clock=clock)
    streamer = SetpointStreamer(vehicle, clock=clock)

    async def autopilot_feedback() -> None:
        seen = 0
        while not streamer.stopped.is_set() or seen < 2:
            await clock.sleep_until(clock.monotonic() + 0.01)
            fired = _commands(vehicle)
            while seen < len(fired):
                seen += 1
                vehicle.push_message("CAMERA_TRIGGER", {"seq": seen - 1, "time_usec": 1000 * seen})

    line = Line()
    _, events, _ = await asyncio.gather(
        streamer.run(line),
        camera.run(streamer, planned_viewpoints(line, [1.0, 2.0])),
        autopilot_feedback(),
    )
    assert len(events) == 2
    assert [(f.index, f.seq) for f in camera.feedback] == [(0, 0), (1, 1)]


async def test_no_triggers_after_the_streamer_stops_abnormally() -> None:
    clock = ManualClock()
    vehicle = MovingVehicle(clock)
    camera = CameraTrigger(vehicle, NoCameraBackend(), clock=clock)
    streamer = SetpointStreamer(vehicle, clock=clock)
    # tracking starts about 1.2 s in; the pilot takes over about 2.5 s into the trajectory
    clock.call_at(clock.monotonic() + 3.7, lambda: vehicle.set_mode(FlightMode.POSCTL))
    line = Line()
    result, events = await asyncio.gather(
        streamer.run(line), camera.run(streamer, planned_viewpoints(line, [1.0, 2.0, 3.0, 4.0]))
    )
    assert result.reason is StopReason.MODE_LEFT_OFFBOARD
    assert [e.index for e in events] == [0, 1]  # viewpoint 2 (at 2.3 s with the lag) not taken
    assert all(e.accepted is None and e.backend == "none" for e in events)


def test_settings_out_of_range_are_refused() -> None:
    vehicle = FakeVehicle(ManualClock())
    with pytest.raises(ValueError, match="latency_s"):
        CameraTrigger(vehicle, NoCameraBackend(), rules=TriggerRules(latency_s=-0.1))
    with pytest.raises(ValueError, match="miss_tolerance_m"):
        CameraTrigger(vehicle, NoCameraBackend(), rules=TriggerRules(miss_tolerance_m=0.0))
    with pytest.raises(ValueError, match=r"camera\.backend"):
        make_backend("gpio", vehicle)


async def test_preflight_refuses_trig_mode_zero() -> None:
    clock = ManualClock()
    with pytest.raises(CameraPreflightError, match="TRIG_MODE is 0"):
        await MavlinkAutopilotBackend(FakeVehicle(clock, params={"TRIG_MODE": 0})).preflight()
    with pytest.raises(CameraPreflightError, match="cannot read TRIG_MODE"):
        await MavlinkAutopilotBackend(FakeVehicle(clock, params={})).preflight()
    await MavlinkAutopilotBackend(FakeVehicle(clock, params={"TRIG_MODE": 4})).preflight()


async def test_mavlink_camera_backend_numbers_each_capture() -> None:
    clock = ManualClock()
    vehicle = FakeVehicle(clock)
    backend = MavlinkCameraBackend(vehicle, component_id=100)
    assert (await backend.fire(0))[0] is True
    await backend.fire(1)
    vehicle.command_result = 4  # MAV_RESULT_FAILED
    accepted, result = await backend.fire(2)
    assert accepted is False and "4" in result
    sent = [(c[1], c[2][2], c[2][3], c[3]) for c in vehicle.commands]
    assert sent == [
        (MAV_CMD_IMAGE_START_CAPTURE, 1.0, 1.0, 100),
        (MAV_CMD_IMAGE_START_CAPTURE, 1.0, 2.0, 100),
        (MAV_CMD_IMAGE_START_CAPTURE, 1.0, 3.0, 100),
    ]


class FailingBackend:
    """A backend whose command for some viewpoints fails the way a link does, or with a bug."""

    name = "failing"

    def __init__(self, fail: dict[int, BaseException]) -> None:
        self.fail = fail
        self.fired: list[int] = []

    async def preflight(self) -> None:
        return None

    async def fire(self, index: int) -> tuple[bool | None, str]:
        self.fired.append(index)
        if index in self.fail:
            raise self.fail[index]
        return True, "MAV_RESULT 0"

    def feedback(self) -> None:
        return None


async def test_a_backend_that_raises_is_recorded_failed_and_the_next_viewpoints_still_fire() -> (
    None
):
    """The command for viewpoint 1 times out in the link: its event says so (not accepted,
    the error quoted) with the position it would have had, and viewpoint 2 fires as usual."""
    clock = ManualClock()
    vehicle = MovingVehicle(clock)
    backend = FailingBackend({1: CommandTimeout("command 203", 1.0)})
    camera = CameraTrigger(vehicle, backend, clock=clock)
    line = Line()
    reason, events, _ = await _fly(clock, vehicle, camera, line, [1.0, 2.0, 3.0])
    assert reason is StopReason.COMPLETED
    assert backend.fired == [0, 1, 2]
    assert [e.index for e in events] == [0, 1, 2]
    assert [e.accepted for e in events] == [True, False, True]
    failed = events[1]
    assert failed.fired_by == "crossing" and not failed.missed
    assert failed.result.startswith("failed: ") and "no answer within 1 s" in failed.result
    assert abs(failed.along_m) < 0.15  # measured at its exposure like any other


async def test_a_backend_bug_is_not_swallowed() -> None:
    """Not a VehicleError: the trigger run raises it, for the mission to abort on, rather
    than flying on with a camera that silently stopped."""
    clock = ManualClock()
    vehicle = MovingVehicle(clock)
    camera = CameraTrigger(vehicle, FailingBackend({0: RuntimeError("driver bug")}), clock=clock)
    line = Line()
    streamer = SetpointStreamer(vehicle, clock=clock)
    run = asyncio.create_task(camera.run(streamer, planned_viewpoints(line, [1.0, 2.0])))
    result = await streamer.run(line)
    assert result.reason is StopReason.COMPLETED
    with pytest.raises(RuntimeError, match="driver bug"):
        await run
