"""Camera triggers: when to fire, how (backends), and what each trigger saw.

When: the vehicle trails its setpoint by ``tracking_lag_s`` (PX4's position controller)
and the camera exposes ``latency_s`` after the command, so the trigger for the viewpoint
planned at ``t_i`` fires at ``t_i - latency_s + tracking_lag_s`` on the trajectory clock:
the exposure then happens where the vehicle really is at the viewpoint.

How:
- ``mavlink-autopilot``: COMMAND_LONG ``MAV_CMD_DO_DIGICAM_CONTROL`` (param5 = 1: one shot)
  to PX4, whose camera_trigger module fires the camera and reports ``CAMERA_TRIGGER``.
  PX4 starts that module only when ``TRIG_MODE`` is non-zero at boot; with 0 the command
  is silently dropped, so preflight refuses to fly.
- ``mavlink-camera``: ``MAV_CMD_IMAGE_START_CAPTURE`` to a MAVLink camera component,
  which answers ``CAMERA_IMAGE_CAPTURED``.
- ``none``: nothing is sent; the events are still recorded (planned vs measured).

What: each :class:`TriggerEvent` carries the planned and actual times and the measured
position and speed at the instant the picture is taken (command + ``latency_s``, from the
link's cached telemetry extrapolated to that instant), and the autopilot's feedback is
matched to it when it arrives.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

from onboard.vehicle.clock import MonotonicClock
from onboard.vehicle.protocol import Clock, Vector3, Vehicle, VehicleError

log = logging.getLogger(__name__)

MAV_CMD_DO_DIGICAM_CONTROL = 203
MAV_CMD_IMAGE_START_CAPTURE = 2000
MAV_COMP_ID_AUTOPILOT1 = 1


class CameraError(VehicleError):
    pass


class CameraPreflightError(CameraError):
    """The camera cannot take the survey's pictures; the vehicle must not fly it."""


# --------------------------------------------------------------------------------------
# When: pure.
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlannedTrigger:
    index: int
    t_viewpoint: float  # planned time at the viewpoint, trajectory clock
    t_fire: float  # when the command goes out, trajectory clock


def plan_triggers(
    viewpoint_times: Sequence[float], latency_s: float, tracking_lag_s: float
) -> list[PlannedTrigger]:
    """One trigger per viewpoint at ``t_i - latency_s + tracking_lag_s`` (never before 0)."""
    for name, value in (("latency_s", latency_s), ("tracking_lag_s", tracking_lag_s)):
        if not (math.isfinite(value) and 0.0 <= value <= 2.0):
            raise ValueError(f"{name}: must be in [0, 2] s, got {value}")
    times = [float(t) for t in viewpoint_times]
    for i, t in enumerate(times):
        if not (math.isfinite(t) and t >= 0.0):
            raise ValueError(f"viewpoint_times[{i}]: must be a finite time >= 0 s, got {t}")
        if i and t < times[i - 1]:
            raise ValueError(
                f"viewpoint_times[{i}]: {t} is before viewpoint {i - 1} ({times[i - 1]})"
            )
    offset = tracking_lag_s - latency_s
    return [PlannedTrigger(i, t, max(0.0, t + offset)) for i, t in enumerate(times)]


# --------------------------------------------------------------------------------------
# What each trigger saw.
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TriggerEvent:
    index: int
    backend: str
    t_viewpoint: float  # planned, trajectory clock
    t_fire_planned: float
    t_fire_actual: float  # trajectory clock when the command was handed to the link
    t_exposure: float  # t_fire_actual + latency_s: when the picture is taken
    fired_monotonic_s: float
    fired_utc_s: float
    position_ned: Vector3  # measured at the exposure (latest telemetry, extrapolated to it)
    velocity_ned: Vector3
    speed: float
    telemetry_age_s: float  # age of the telemetry sample it was extrapolated from
    accepted: bool | None  # the autopilot's ack; None for the "none" backend
    result: str
    ack_latency_s: float


@dataclass(frozen=True)
class TriggerFeedback:
    """The autopilot's or camera's word that a picture was taken."""

    index: int | None  # the trigger it was matched to (oldest unmatched), None if none
    message: str  # CAMERA_TRIGGER or CAMERA_IMAGE_CAPTURED
    seq: int
    time_usec: int
    received_monotonic_s: float


def measured_state(vehicle: Vehicle, now: float) -> tuple[Vector3, Vector3, float, float]:
    """Position extrapolated to ``now`` from the latest telemetry, velocity, speed, age."""
    snap = vehicle.telemetry
    age = now - snap.position_time_s if math.isfinite(snap.position_time_s) else math.nan
    dt = age if math.isfinite(age) and 0.0 <= age <= 0.5 else 0.0
    p, v = snap.position_ned, snap.velocity_ned
    position = (p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt)
    return position, v, snap.speed, age


# --------------------------------------------------------------------------------------
# How: backends.
# --------------------------------------------------------------------------------------


class TriggerBackend(Protocol):
    name: str

    async def preflight(self) -> None: ...

    async def fire(self, index: int) -> tuple[bool | None, str]: ...

    def feedback(self) -> AsyncIterator[tuple[str, int, int]] | None: ...


class MavlinkAutopilotBackend:
    """DO_DIGICAM_CONTROL to PX4's camera_trigger; feedback from CAMERA_TRIGGER."""

    name = "mavlink-autopilot"

    def __init__(self, vehicle: Vehicle) -> None:
        self._vehicle = vehicle

    async def preflight(self) -> None:
        try:
            trig_mode = await self._vehicle.get_param_int("TRIG_MODE")
        except VehicleError as error:
            raise CameraPreflightError(f"camera: cannot read TRIG_MODE ({error})") from None
        if trig_mode == 0:
            raise CameraPreflightError(
                "camera: TRIG_MODE is 0, PX4's camera trigger is disabled and every picture "
                "would be silently lost; set TRIG_MODE (1 = on command) and reboot the autopilot"
            )

    async def fire(self, index: int) -> tuple[bool | None, str]:
        # param5 = 1: take one shot; param7 = 0: a real shot (1 would be an unlogged test shot).
        ack = await self._vehicle.command_long(
            MAV_CMD_DO_DIGICAM_CONTROL,
            (0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0),
            target_component=MAV_COMP_ID_AUTOPILOT1,
        )
        return ack.accepted, f"MAV_RESULT {ack.result}"

    async def feedback(self) -> AsyncIterator[tuple[str, int, int]]:
        async for message in self._vehicle.mavlink_messages("CAMERA_TRIGGER"):
            yield (
                "CAMERA_TRIGGER",
                int(message.fields.get("seq", -1)),
                int(message.fields.get("time_usec", 0)),
            )


class MavlinkCameraBackend:
    """IMAGE_START_CAPTURE to a MAVLink camera; feedback from CAMERA_IMAGE_CAPTURED."""

    name = "mavlink-camera"

    def __init__(self, vehicle: Vehicle, component_id: int = 100) -> None:
        if not 1 <= component_id <= 255:
            raise ValueError(f"component_id: must be in [1, 255], got {component_id}")
        self._vehicle = vehicle
        self.component_id = component_id
        self._sequence = 0

    async def preflight(self) -> None:
        return None

    async def fire(self, index: int) -> tuple[bool | None, str]:
        # One image (param3 = 1) with a capture sequence number (param4) that grows per
        # command, so a re-transmitted command cannot take a second picture.
        self._sequence += 1
        ack = await self._vehicle.command_long(
            MAV_CMD_IMAGE_START_CAPTURE,
            (0.0, 0.0, 1.0, float(self._sequence), 0.0, 0.0, 0.0),
            target_component=self.component_id,
        )
        return ack.accepted, f"MAV_RESULT {ack.result}"

    async def feedback(self) -> AsyncIterator[tuple[str, int, int]]:
        async for message in self._vehicle.mavlink_messages("CAMERA_IMAGE_CAPTURED"):
            if message.component_id != self.component_id:
                continue
            yield (
                "CAMERA_IMAGE_CAPTURED",
                int(message.fields.get("image_index", -1)),
                int(message.fields.get("time_utc", 0)) * 1000,
            )


class NoCameraBackend:
    name = "none"

    async def preflight(self) -> None:
        return None

    async def fire(self, index: int) -> tuple[bool | None, str]:
        return None, "no camera"

    def feedback(self) -> None:
        return None


def make_backend(name: str, vehicle: Vehicle, component_id: int = 100) -> TriggerBackend:
    """The backend the config names (``camera.backend``)."""
    if name == "mavlink-autopilot":
        return MavlinkAutopilotBackend(vehicle)
    if name == "mavlink-camera":
        return MavlinkCameraBackend(vehicle, component_id)
    if name == "none":
        return NoCameraBackend()
    raise ValueError(
        f"camera.backend: {name!r} is not one of 'mavlink-autopilot', 'mavlink-camera', 'none'"
    )


# --------------------------------------------------------------------------------------
# The scheduler.
# --------------------------------------------------------------------------------------


class TrajectoryClockSource(Protocol):
    """What the triggers need from the streamer (``SetpointStreamer`` has all of it)."""

    tracking_started: asyncio.Event
    stopped: asyncio.Event
    tracking_origin_s: float | None

    @property
    def stop_reason(self) -> object: ...


class CameraTrigger:
    """Fires one trigger per viewpoint on the streamer's trajectory clock."""

    def __init__(
        self,
        vehicle: Vehicle,
        backend: TriggerBackend,
        *,
        latency_s: float = 0.05,
        tracking_lag_s: float = 0.25,
        clock: Clock | None = None,
        on_trigger: Callable[[TriggerEvent], None] | None = None,
        on_feedback: Callable[[TriggerFeedback], None] | None = None,
        utc: Callable[[], float] = time.time,
    ) -> None:
        plan_triggers((), latency_s, tracking_lag_s)  # validates the two settings
        self._vehicle = vehicle
        self.backend = backend
        self.latency_s = latency_s
        self.tracking_lag_s = tracking_lag_s
        self._clock: Clock = clock if clock is not None else MonotonicClock()
        self._on_trigger = on_trigger
        self._on_feedback = on_feedback
        self._utc = utc
        self.events: list[TriggerEvent] = []
        self.feedback: list[TriggerFeedback] = []
        self._unmatched: list[int] = []

    async def preflight(self) -> None:
        await self.backend.preflight()

    async def run(
        self, source: TrajectoryClockSource, viewpoint_times: Sequence[float]
    ) -> list[TriggerEvent]:
        """Fire every planned trigger; stop early if the streamer stopped other than by
        completing (pictures off the plan are no use, and the vehicle is no longer ours)."""
        planned = plan_triggers(viewpoint_times, self.latency_s, self.tracking_lag_s)
        feedback_task = asyncio.create_task(self._collect_feedback())
        firing: list[asyncio.Task[None]] = []
        try:
            if not await self._wait_or_stopped(source.tracking_started.wait(), source):
                return self.events
            origin = source.tracking_origin_s
            assert origin is not None
            for trigger in planned:
                due = origin + trigger.t_fire
                if not await self._wait_or_stopped(self._clock.sleep_until(due), source):
                    log.warning(
                        "streamer stopped: triggers from viewpoint %d on cancelled", trigger.index
                    )
                    break
                firing.append(asyncio.create_task(self._fire(trigger, origin)))
            if firing:
                await asyncio.gather(*firing)
            # Feedback may trail the ack; give it a moment before the collector stops.
            await self._clock.sleep_until(self._clock.monotonic() + 0.5)
        finally:
            for task in firing:
                task.cancel()
            feedback_task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await feedback_task
        return sorted(self.events, key=lambda e: e.index)

    async def _wait_or_stopped(self, waiting: object, source: TrajectoryClockSource) -> bool:
        """True when ``waiting`` finished; False if the streamer stopped abnormally first."""
        wait_task = asyncio.ensure_future(waiting)  # type: ignore[arg-type]
        stop_task = asyncio.ensure_future(source.stopped.wait())
        try:
            while True:
                done, _ = await asyncio.wait(
                    {wait_task, stop_task}, return_when=asyncio.FIRST_COMPLETED
                )
                if wait_task in done:
                    return True
                if not self._stopped_abnormally(source):
                    await wait_task  # completed: keep to the schedule
                    return True
                return False
        finally:
            for task in (wait_task, stop_task):
                if not task.done():
                    task.cancel()

    @staticmethod
    def _stopped_abnormally(source: TrajectoryClockSource) -> bool:
        reason = source.stop_reason
        return reason is not None and getattr(reason, "value", reason) != "completed"

    async def _fire(self, trigger: PlannedTrigger, origin: float) -> None:
        fired = self._clock.monotonic()
        utc = self._utc()
        self._unmatched.append(trigger.index)
        acked_at: list[float] = []

        async def command() -> tuple[bool | None, str]:
            try:
                return await self.backend.fire(trigger.index)
            finally:
                acked_at.append(self._clock.monotonic())

        sending = asyncio.ensure_future(command())
        # The picture is taken latency_s after the command: that is the instant whose
        # position and speed matter (coverage and blur), so measure it then.
        exposure = fired + self.latency_s
        await self._clock.sleep_until(exposure)
        position, velocity, speed, age = measured_state(self._vehicle, exposure)
        try:
            accepted, result = await sending
        except VehicleError as error:
            accepted, result = False, f"failed: {error}"
            log.warning("trigger %d failed: %s", trigger.index, error)
        event = TriggerEvent(
            index=trigger.index,
            backend=self.backend.name,
            t_viewpoint=trigger.t_viewpoint,
            t_fire_planned=trigger.t_fire,
            t_fire_actual=fired - origin,
            t_exposure=exposure - origin,
            fired_monotonic_s=fired,
            fired_utc_s=utc,
            position_ned=position,
            velocity_ned=velocity,
            speed=speed,
            telemetry_age_s=age,
            accepted=accepted,
            result=result,
            ack_latency_s=(acked_at[0] if acked_at else self._clock.monotonic()) - fired,
        )
        self.events.append(event)
        if self._on_trigger is not None:
            try:
                self._on_trigger(event)
            except Exception:
                log.exception("trigger recorder failed")

    async def _collect_feedback(self) -> None:
        stream = self.backend.feedback()
        if stream is None:
            return
        async for message, seq, time_usec in stream:
            index = self._unmatched.pop(0) if self._unmatched else None
            item = TriggerFeedback(index, message, seq, time_usec, self._clock.monotonic())
            self.feedback.append(item)
            if self._on_feedback is not None:
                try:
                    self._on_feedback(item)
                except Exception:
                    log.exception("trigger feedback recorder failed")
