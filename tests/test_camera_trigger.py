"""Camera trigger timing, backends and preflight, on an injected clock and a scripted vehicle."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

import pytest

from onboard.vehicle.camera import (
    MAV_CMD_DO_DIGICAM_CONTROL,
    MAV_CMD_IMAGE_START_CAPTURE,
    CameraPreflightError,
    CameraTrigger,
    MavlinkAutopilotBackend,
    MavlinkCameraBackend,
    NoCameraBackend,
    TriggerEvent,
    make_backend,
    plan_triggers,
)
from onboard.vehicle.clock import ManualClock
from onboard.vehicle.fake import FakeVehicle
from onboard.vehicle.protocol import FlightMode
from onboard.vehicle.streamer import SetpointStreamer, StopReason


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


def test_plan_fires_latency_early_and_lag_late() -> None:
    planned = plan_triggers([0.0, 1.0, 2.5], latency_s=0.05, tracking_lag_s=0.25)
    assert [p.t_fire for p in planned] == pytest.approx([0.2, 1.2, 2.7])
    assert [p.t_viewpoint for p in planned] == [0.0, 1.0, 2.5]
    early = plan_triggers([0.0, 1.0], latency_s=0.3, tracking_lag_s=0.0)
    assert early[0].t_fire == 0.0  # never before the trajectory starts
    with pytest.raises(ValueError, match=r"viewpoint_times\[1\]"):
        plan_triggers([2.0, 1.0], 0.05, 0.25)
    with pytest.raises(ValueError, match="latency_s"):
        plan_triggers([1.0], -0.1, 0.25)
    with pytest.raises(ValueError, match=r"camera\.backend"):
        make_backend("gpio", FakeVehicle(ManualClock()))


async def _fly(
    clock: ManualClock, vehicle: FakeVehicle, camera: CameraTrigger, times: list[float]
) -> tuple[StopReason, list[TriggerEvent], SetpointStreamer]:
    streamer = SetpointStreamer(vehicle, clock=clock)
    result, events = await asyncio.gather(streamer.run(Line()), camera.run(streamer, times))
    return result.reason, events, streamer


async def test_triggers_fire_on_the_trajectory_clock_with_measured_state() -> None:
    clock = ManualClock()
    vehicle = FakeVehicle(clock, params={"TRIG_MODE": 1})
    backend = MavlinkAutopilotBackend(vehicle)
    recorded: list[TriggerEvent] = []
    camera = CameraTrigger(
        vehicle,
        backend,
        latency_s=0.05,
        tracking_lag_s=0.25,
        clock=clock,
        on_trigger=recorded.append,
    )
    await camera.preflight()

    times = [1.0, 2.0, 3.0, 4.0]
    reason, events, _ = await _fly(clock, vehicle, camera, times)
    assert reason is StopReason.COMPLETED
    assert [e.index for e in events] == [0, 1, 2, 3] == [e.index for e in recorded]
    for event, t in zip(events, times, strict=True):
        assert event.t_viewpoint == t
        assert event.t_fire_planned == pytest.approx(t + 0.2)
        assert event.t_fire_actual == pytest.approx(t + 0.2, abs=1e-9)
        assert event.t_exposure == pytest.approx(t + 0.25, abs=1e-9)
        # the fake tracks perfectly: measured = setpoint, extrapolated to the exposure
        assert event.position_ned[0] == pytest.approx(2.0 * (t + 0.25), abs=1e-6)
        assert event.speed == pytest.approx(2.0)
        assert event.accepted is True
    commands = [c for c in vehicle.commands if c[1] == MAV_CMD_DO_DIGICAM_CONTROL]
    assert len(commands) == 4
    assert all(
        params[4] == 1.0 and params[6] == 0.0 and target == 1 for _, _, params, target in commands
    )


async def test_feedback_is_matched_to_the_oldest_unanswered_trigger() -> None:
    clock = ManualClock()
    vehicle = FakeVehicle(clock, params={"TRIG_MODE": 1})
    camera = CameraTrigger(vehicle, MavlinkAutopilotBackend(vehicle), clock=clock)
    streamer = SetpointStreamer(vehicle, clock=clock)

    async def autopilot_feedback() -> None:
        seen = 0
        while not streamer.stopped.is_set() or seen < 2:
            await clock.sleep_until(clock.monotonic() + 0.01)
            fired = [c for c in vehicle.commands if c[1] == MAV_CMD_DO_DIGICAM_CONTROL]
            while seen < len(fired):
                seen += 1
                vehicle.push_message("CAMERA_TRIGGER", {"seq": seen - 1, "time_usec": 1000 * seen})

    _, events, _ = await asyncio.gather(
        streamer.run(Line()), camera.run(streamer, [1.0, 2.0]), autopilot_feedback()
    )
    assert len(events) == 2
    assert [(f.index, f.seq) for f in camera.feedback] == [(0, 0), (1, 1)]


async def test_no_triggers_after_the_streamer_stops_abnormally() -> None:
    clock = ManualClock()
    vehicle = FakeVehicle(clock)
    camera = CameraTrigger(vehicle, NoCameraBackend(), clock=clock)
    streamer = SetpointStreamer(vehicle, clock=clock)
    # tracking starts about 1.2 s in; the pilot takes over about 2.5 s into the trajectory
    clock.call_at(clock.monotonic() + 3.7, lambda: vehicle.set_mode(FlightMode.POSCTL))
    result, events = await asyncio.gather(
        streamer.run(Line()), camera.run(streamer, [1.0, 2.0, 3.0, 4.0])
    )
    assert result.reason is StopReason.MODE_LEFT_OFFBOARD
    assert [e.index for e in events] == [0, 1]
    assert all(e.accepted is None and e.backend == "none" for e in events)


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
