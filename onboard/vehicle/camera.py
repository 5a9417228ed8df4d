"""Camera triggers: when to fire, how (backends), and what each trigger saw.

When: on position. Each viewpoint has a plane through it, perpendicular to the planned
velocity there (``trigger_geometry``); the picture is wanted where the vehicle *really*
crosses that plane, wherever PX4's lag has put it in time. On every telemetry sample the
crossing instant is predicted from the measured position and velocity, dated back by
``link_latency_s`` (the sample's age on arrival), and the command is scheduled for that
instant minus ``latency_s`` (command to exposure), so the exposure lands on the plane rather
than wherever the next poll happens to be. At 50 Hz telemetry (requested by the link) the
prediction is never more than a period old: within 0.1 m along the lane at 5 m/s.

- ``crossing``: the normal case, at a viewpoint the plan passes at speed.
- ``closest_approach``: where the plan (nearly) stops at the viewpoint, the plane is
  undefined; the picture is taken when the vehicle is nearest the viewpoint.
- ``planned_time``: the fallback, when no crossing can be predicted in time (telemetry
  stale, the vehicle not closing on the plane): the planned time plus the lag measured on
  this flight (the median of the crossings so far; ``tracking_lag_s`` until the first).
- ``missed``: a trigger that can no longer fire at its viewpoint (the vehicle passed the
  plane by more than ``miss_tolerance_m`` before the command could go out, e.g. after the
  daemon was frozen, or no crossing within ``crossing_window_s`` of its expected time) is
  recorded with the reason and never fired late. Viewpoints are taken strictly in order,
  so a later one never fires before an earlier one.

How:
- ``mavlink-autopilot``: COMMAND_LONG ``MAV_CMD_DO_DIGICAM_CONTROL`` (param5 = 1: one shot)
  to PX4, whose camera_trigger module fires the camera and reports ``CAMERA_TRIGGER``.
  PX4 starts that module only when ``TRIG_MODE`` is non-zero at boot; with 0 the command
  is silently dropped, so preflight refuses to fly.
- ``mavlink-camera``: ``MAV_CMD_IMAGE_START_CAPTURE`` to a MAVLink camera component,
  which answers ``CAMERA_IMAGE_CAPTURED``.
- ``none``: nothing is sent; the events are still recorded (planned vs measured).

What: each :class:`TriggerEvent` carries how it was fired, the planned and actual times,
the measured position and speed at the instant the picture is taken (command +
``latency_s``, the link's latest telemetry extrapolated to it), and the offsets from the
viewpoint along and across its lane; the autopilot's feedback is matched to it later.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import statistics
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol, SupportsFloat

from onboard.vehicle import trigger_geometry as geo
from onboard.vehicle.clock import MonotonicClock
from onboard.vehicle.listeners import notify
from onboard.vehicle.protocol import Clock, TelemetrySnapshot, Vector3, Vehicle, VehicleError
from onboard.vehicle.trigger_rules import PASSED_STOP_FACTOR, STOP_SPEED_M_S, TriggerRules

log = logging.getLogger(__name__)

MAV_CMD_DO_DIGICAM_CONTROL = 203
MAV_CMD_IMAGE_START_CAPTURE = 2000
MAV_COMP_ID_AUTOPILOT1 = 1

MAX_LATE_S = 0.1
"""A time-based fire (the fallback) more than this after its instant is a miss, not a
picture: at survey speed that is already ``miss_tolerance_m`` off."""
STALE_TELEMETRY_S = 0.25
"""Position older than this (on arrival time) predicts nothing: the fallback takes over."""
STALL_GAP_S = 0.3
"""Telemetry arrivals (or our own wake-ups) further apart than this mean the daemon or the
link stalled; samples arriving in a burst right after may be old ones stamped new."""
RESYNC_S = 0.1
"""After a stall, positions are not trusted for this long (the backlog drains)."""
LAG_SAMPLES = 5

FiredBy = Literal["crossing", "closest_approach", "planned_time", "missed"]
FIRED_BY: tuple[str, ...] = ("crossing", "closest_approach", "planned_time", "missed")


class CameraError(VehicleError):
    pass


class CameraPreflightError(CameraError):
    """The camera cannot take the survey's pictures; the vehicle must not fly it."""


# --------------------------------------------------------------------------------------
# When: pure.
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlannedViewpoint:
    """A viewpoint as the trigger needs it: when the plan is there, where, how fast, and
    its lane frame (the plane's normal is ``frame.along``)."""

    index: int
    t_viewpoint: float  # planned time at the viewpoint, trajectory clock
    position_ned: Vector3
    velocity_ned: Vector3  # planned velocity there
    frame: geo.LaneFrame

    @property
    def planned_speed(self) -> float:
        return math.sqrt(sum(v * v for v in self.velocity_ned))

    @property
    def stop(self) -> bool:
        return self.planned_speed < STOP_SPEED_M_S


def _vec3(value: Iterable[SupportsFloat], name: str) -> Vector3:
    out = tuple(float(v) for v in value)
    if len(out) != 3 or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name}: must be 3 finite numbers, got {out}")
    return (out[0], out[1], out[2])


def planned_viewpoints(
    trajectory: Any,
    viewpoint_times: Sequence[float],
    positions_ned: Sequence[Sequence[float]] | None = None,
) -> list[PlannedViewpoint]:
    """The viewpoints of a plan: ``trajectory.sample(t)`` gives the planned velocity at
    each time; the positions are the survey's viewpoints (default: the plan's own).

    The lane direction is the planned velocity; at a stop, the direction the plan comes in
    from (its velocity shortly before), else the line from the previous viewpoint."""
    times = [float(t) for t in viewpoint_times]
    for i, t in enumerate(times):
        if not (math.isfinite(t) and t >= 0.0):
            raise ValueError(f"viewpoint_times[{i}]: must be a finite time >= 0 s, got {t}")
        if i and t < times[i - 1]:
            raise ValueError(
                f"viewpoint_times[{i}]: {t} is before viewpoint {i - 1} ({times[i - 1]})"
            )
    if positions_ned is not None and len(positions_ned) != len(times):
        raise ValueError(
            f"positions_ned: {len(positions_ned)} positions for {len(times)} viewpoint times"
        )
    positions: list[Vector3] = []
    velocities: list[Vector3] = []
    for i, t in enumerate(times):
        sample = trajectory.sample(t)
        given = positions_ned[i] if positions_ned is not None else sample.position
        positions.append(_vec3(given, f"positions_ned[{i}]"))
        velocities.append(_vec3(sample.velocity, f"velocity at viewpoint {i}"))
    out: list[PlannedViewpoint] = []
    for i, (t, p, v) in enumerate(zip(times, positions, velocities, strict=True)):
        direction: Sequence[float] | None = (
            v if math.sqrt(sum(x * x for x in v)) >= STOP_SPEED_M_S else None
        )
        for back in (0.25, 0.5, 1.0, 2.0):
            if direction is not None or t - back < 0.0:
                break
            before = _vec3(trajectory.sample(t - back).velocity, f"velocity before viewpoint {i}")
            if geo.horizontal_speed(before) >= STOP_SPEED_M_S:
                direction = before
        if direction is None:
            neighbour = (
                positions[i - 1] if i else (positions[i + 1] if i + 1 < len(positions) else None)
            )
            if neighbour is not None and geo.distance(p, neighbour) > 1e-6:
                direction = (
                    tuple(a - b for a, b in zip(p, neighbour, strict=True))
                    if i
                    else tuple(b - a for a, b in zip(p, neighbour, strict=True))
                )
            else:
                direction = (1.0, 0.0, 0.0)
        out.append(PlannedViewpoint(i, t, p, v, geo.lane_frame(p, direction)))
    return out


@dataclass(frozen=True)
class Sample:
    """A measured state: position and velocity at ``t_measured`` (the autopilot's instant:
    arrival minus the link latency, on the trigger's clock)."""

    position_ned: Vector3
    velocity_ned: Vector3
    t_measured: float


@dataclass(frozen=True)
class Window:
    """The monotonic instants of one viewpoint: crossings count from ``open_at`` to
    ``close_at``; ``fallback_at`` is the planned time plus the lag, minus the latency."""

    open_at: float
    fallback_at: float
    close_at: float


def trigger_window(origin: float, t_viewpoint: float, lag_s: float, rules: TriggerRules) -> Window:
    expected = origin + t_viewpoint + lag_s
    return Window(
        open_at=expected - rules.crossing_window_s,
        fallback_at=max(origin, expected - rules.latency_s),
        close_at=expected + rules.crossing_window_s,
    )


@dataclass(frozen=True)
class Decision:
    """``wait`` (decide again on the next sample, or at ``until`` at the latest), ``fire``
    now by ``method``, or ``missed`` with ``reason``."""

    action: Literal["wait", "fire", "missed"]
    method: FiredBy | None = None
    until: float = math.inf
    reason: str = ""


_NOW_S = 1e-3  # an instant this close is now (a timer wakes a little late, never early)


def _wait(until: float) -> Decision:
    return Decision("wait", until=until)


def _fire(method: FiredBy, reason: str = "") -> Decision:
    return Decision("fire", method, reason=reason)


def _missed(reason: str) -> Decision:
    return Decision("missed", "missed", reason=reason)


def _fallback(now: float, window: Window, why: str) -> Decision:
    if now < window.fallback_at - _NOW_S:
        return _wait(window.fallback_at)
    late = now - window.fallback_at
    if late <= MAX_LATE_S:
        return _fire("planned_time", why)
    return _missed(f"{why}; its planned time plus lag passed {late:.2f} s ago")


def _closed_or_early(
    now: float, window: Window, rules: TriggerRules, kind: str, where: str
) -> Decision | None:
    """Missed once the window has closed with no ``kind`` (crossing, approach) seen; wait
    while the fallback instant is still ahead; None: decide on."""
    if now >= window.close_at:
        return _missed(
            f"no {kind} within {rules.crossing_window_s:g} s of its expected time ({where})"
        )
    if now < window.fallback_at - _NOW_S:
        return _wait(window.fallback_at)
    return None


def decide(
    viewpoint: PlannedViewpoint,
    sample: Sample | None,
    now: float,
    window: Window,
    rules: TriggerRules,
    why_no_sample: str = "no telemetry",
) -> Decision:
    """What to do about one viewpoint at ``now`` given the latest measured state.

    Pure: the scheduler calls it on every telemetry sample and at the instant it asked to
    be woken; the same numbers always give the same answer."""
    if now < window.open_at - _NOW_S:
        return _wait(window.open_at)
    if sample is None:
        return _fallback(now, window, why_no_sample)
    # Where the exposure would be if the command went out now.
    exposure = geo.extrapolate(
        sample.position_ned, sample.velocity_ned, now + rules.latency_s - sample.t_measured
    )
    tolerance = rules.miss_tolerance_m
    if viewpoint.stop:
        return _decide_stop(viewpoint, sample, now, window, rules, exposure)
    along, _ = geo.lane_offsets(viewpoint.frame, exposure)
    closing = geo.closing_speed(viewpoint.frame, sample.velocity_ned)
    if along >= 0.0 and closing > 0.0:
        # Through the plane the lane's way: now or never.
        if along <= tolerance:
            return _fire("crossing", f"{along:.2f} m past the plane")
        return _missed(
            f"passed the viewpoint's plane {along:.2f} m before the trigger could go out "
            f"(miss_tolerance_m {tolerance:g})"
        )
    if along < 0.0:
        t_cross = geo.crossing_time(
            viewpoint.frame, sample.position_ned, sample.velocity_ned, sample.t_measured
        )
        if t_cross is not None and t_cross - rules.latency_s <= window.close_at:
            fire_at = t_cross - rules.latency_s
            return _fire("crossing") if fire_at <= now + _NOW_S else _wait(fire_at)
    # Not closing on the plane in time: short of it, or beyond it coming back (a turn
    # into the lane overshoots the first viewpoint's plane before it comes through it).
    where = f"{-along:.2f} m before" if along < 0.0 else f"{along:.2f} m beyond, moving back to"
    overdue = _closed_or_early(now, window, rules, "crossing", f"{where} the plane")
    if overdue is not None:
        return overdue
    if abs(along) <= tolerance:
        return _fire("closest_approach", f"halted {where} the plane")
    return _fallback(
        now, window, f"no crossing predicted: {where} the plane, closing at {closing:.2f} m/s"
    )


def _decide_stop(
    viewpoint: PlannedViewpoint,
    sample: Sample,
    now: float,
    window: Window,
    rules: TriggerRules,
    exposure: Vector3,
) -> Decision:
    """A stop: the picture at the vehicle's closest approach to the viewpoint."""
    speed = math.sqrt(sum(v * v for v in sample.velocity_ned))
    target = viewpoint.position_ned
    tolerance = rules.miss_tolerance_m
    away = geo.distance(exposure, target)
    t_near = geo.closest_approach_time(target, exposure, sample.velocity_ned, now + rules.latency_s)
    approaching = t_near > now + rules.latency_s + _NOW_S
    if approaching:
        closing_fast = speed >= geo.MIN_CLOSING_SPEED_M_S
        fire_at = t_near - rules.latency_s
        if closing_fast and fire_at <= window.close_at:
            return _wait(fire_at)
    # Nearest now (hovering, slowing to a halt, or moving away).
    if away <= tolerance:
        return _fire("closest_approach", f"{away:.2f} m from the viewpoint")
    if speed >= geo.MIN_CLOSING_SPEED_M_S and away <= PASSED_STOP_FACTOR * tolerance:
        # Just past it and moving away: a vehicle overshooting the stop (PX4 braking late
        # at the survey's last viewpoint) is no nearer later, and the planned-time fallback
        # would fire further off, while it is still carried past.
        return _fire("closest_approach", f"passed {away:.2f} m from the viewpoint")
    overdue = _closed_or_early(now, window, rules, "approach", f"{away:.2f} m away")
    if overdue is not None:
        return overdue
    return _fallback(
        now, window, f"no closest approach predicted: {away:.2f} m away at {speed:.2f} m/s"
    )


# --------------------------------------------------------------------------------------
# What each trigger saw.
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TriggerEvent:
    index: int
    backend: str
    fired_by: FiredBy
    t_viewpoint: float  # planned, trajectory clock
    t_fire_planned: float  # the fallback instant: planned time + lag - latency
    t_fire_actual: float  # trajectory clock when the command was handed to the link
    t_exposure: float  # t_fire_actual + latency_s: when the picture is taken
    fired_monotonic_s: float
    fired_utc_s: float
    position_ned: Vector3  # measured at the exposure (latest telemetry, extrapolated to it)
    velocity_ned: Vector3
    speed: float
    telemetry_age_s: float  # age of the telemetry sample it was extrapolated from
    accepted: bool | None  # the autopilot's ack; None for the "none" backend; False if missed
    result: str
    ack_latency_s: float
    viewpoint_ned: Vector3
    planned_velocity_ned: Vector3
    along_m: float  # exposure position from the viewpoint along the lane (> 0: past it)
    across_m: float  # ... and across it, horizontal (> 0: right of the lane)
    lag_s: float  # the lag (setpoint to vehicle) in use when it was scheduled
    reason: str = ""  # why it was missed, or why a fallback was used

    @property
    def missed(self) -> bool:
        return self.fired_by == "missed"


@dataclass(frozen=True)
class TriggerFeedback:
    """The autopilot's or camera's word that a picture was taken."""

    index: int | None  # the trigger it was matched to (oldest unmatched), None if none
    message: str  # CAMERA_TRIGGER or CAMERA_IMAGE_CAPTURED
    seq: int
    time_usec: int
    received_monotonic_s: float


def measured_state(
    snap: TelemetrySnapshot, now: float, link_latency_s: float = 0.0
) -> tuple[Vector3, Vector3, float, float]:
    """Position extrapolated to ``now`` from a telemetry snapshot, velocity, speed, age.

    The sample was measured ``link_latency_s`` before it arrived (``position_time_s``)."""
    age = now - snap.position_time_s if math.isfinite(snap.position_time_s) else math.nan
    dt = age + link_latency_s if math.isfinite(age) and 0.0 <= age <= 0.5 else 0.0
    position = geo.extrapolate(snap.position_ned, snap.velocity_ned, dt)
    return position, snap.velocity_ned, snap.speed, age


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


class _TelemetryFeed:
    """Wakes the scheduler on every position sample and notices stalls.

    The samples themselves are read from ``vehicle.telemetry`` (always the newest); the
    feed only says *when* one arrived. Arrivals further apart than ``STALL_GAP_S`` mean
    the loop or the link stalled; what arrives in the next ``RESYNC_S`` may be a backlog
    of old positions stamped on arrival, so it is not trusted."""

    def __init__(self, vehicle: Vehicle, clock: Clock) -> None:
        self._vehicle = vehicle
        self._clock = clock
        self._arrived = asyncio.Event()
        self._last_arrival: float | None = None
        self.resync_until = -math.inf
        self.stalls: list[tuple[float, float]] = []  # (when, gap)

    async def run(self) -> None:
        try:
            async for _snap in self._vehicle.positions():
                self.arrived(self._clock.monotonic())
        except VehicleError as error:
            # Without wake-ups on samples the triggers still decide at their own instants
            # (window, fallback), so they degrade to planned-time pictures, not to none.
            log.error("trigger: no position stream (%s): pictures fall back to planned time", error)

    def arrived(self, now: float) -> None:
        self.noticed(now)
        self._last_arrival = now
        event, self._arrived = self._arrived, asyncio.Event()
        event.set()

    def noticed(self, now: float, expected: float | None = None) -> None:
        """A wake-up at ``now`` (``expected`` then, if it was a timer): a stall if late."""
        gaps = []
        if self._last_arrival is not None:
            gaps.append(now - self._last_arrival)
        if expected is not None:
            gaps.append(now - expected)
        gap = max(gaps, default=0.0)
        if gap > STALL_GAP_S and now >= self.resync_until:
            self.stalls.append((now, gap))
            self.resync_until = now + RESYNC_S
            log.warning("trigger: %.2f s without telemetry or a wake-up: resynchronising", gap)

    async def wait(self, until: float) -> None:
        """Until the next sample arrives, or ``until`` at the latest."""
        arrived = asyncio.ensure_future(self._arrived.wait())
        if math.isinf(until):
            try:
                await arrived
            finally:
                arrived.cancel()
            return
        timer = asyncio.ensure_future(self._clock.sleep_until(until))
        try:
            await asyncio.wait({arrived, timer}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in (arrived, timer):
                task.cancel()
        if timer.done() and not timer.cancelled():
            self.noticed(self._clock.monotonic(), until)


@dataclass(frozen=True)
class _Due:
    """One viewpoint being taken: its window on this flight and the lag it assumed."""

    vp: PlannedViewpoint
    origin: float  # monotonic time of trajectory t = 0
    window: Window
    lag: float


class CameraTrigger:
    """Fires one trigger per viewpoint, in order, where the vehicle crosses it."""

    def __init__(
        self,
        vehicle: Vehicle,
        backend: TriggerBackend,
        *,
        rules: TriggerRules | None = None,
        clock: Clock | None = None,
        on_trigger: Callable[[TriggerEvent], None] | None = None,
        on_feedback: Callable[[TriggerFeedback], None] | None = None,
        utc: Callable[[], float] = time.time,
    ) -> None:
        self.rules = rules if rules is not None else TriggerRules()
        self._vehicle = vehicle
        self.backend = backend
        self._clock: Clock = clock if clock is not None else MonotonicClock()
        self._on_trigger = on_trigger
        self._on_feedback = on_feedback
        self._utc = utc
        self.events: list[TriggerEvent] = []
        self.feedback: list[TriggerFeedback] = []
        self.lag_samples: list[float] = []
        self._unmatched: list[int] = []
        self._feed: _TelemetryFeed | None = None
        self._taking: _Due | None = None

    @property
    def measured_lag_s(self) -> float:
        """Setpoint-to-vehicle lag measured on this flight: the median of the last few
        crossings' (actual - planned) times; ``tracking_lag_s`` before the first."""
        if not self.lag_samples:
            return self.rules.tracking_lag_s
        return min(2.0, max(0.0, statistics.median(self.lag_samples[-LAG_SAMPLES:])))

    @property
    def stalls(self) -> list[tuple[float, float]]:
        return list(self._feed.stalls) if self._feed is not None else []

    async def preflight(self) -> None:
        await self.backend.preflight()

    async def run(
        self, source: TrajectoryClockSource, viewpoints: Sequence[PlannedViewpoint]
    ) -> list[TriggerEvent]:
        """Take every viewpoint's picture in order; stop early if the streamer stopped other
        than by completing (pictures off the plan are no use, and the vehicle is no longer
        ours): those viewpoints get no event at all."""
        planned = list(viewpoints)
        for k, vp in enumerate(planned):
            if k and vp.t_viewpoint < planned[k - 1].t_viewpoint:
                raise ValueError(f"viewpoints[{k}]: planned before viewpoint {k - 1}")
        feed = _TelemetryFeed(self._vehicle, self._clock)
        self._feed = feed
        feed_task = asyncio.create_task(feed.run())
        feedback_task = asyncio.create_task(self._collect_feedback())
        firing: list[asyncio.Task[None]] = []
        try:
            if not await self._wait_or_stopped(source.tracking_started.wait(), source):
                return self.events
            origin = source.tracking_origin_s
            assert origin is not None
            for vp in planned:
                taking = self._take(vp, origin, feed, firing)
                if not await self._wait_or_stopped(taking, source):
                    self._missed_at_stop(source, origin)
                    log.warning(
                        "streamer stopped: triggers from viewpoint %d on cancelled", vp.index
                    )
                    break
            if firing:
                await asyncio.gather(*firing)
            # Feedback may trail the ack; give it a moment before the collector stops.
            await self._clock.sleep_until(self._clock.monotonic() + 0.5)
        finally:
            for task in firing:
                task.cancel()
            for task in (feed_task, feedback_task):
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
        return sorted(self.events, key=lambda e: e.index)

    def _sample(self, now: float) -> tuple[Sample | None, str]:
        snap = self._vehicle.telemetry
        if not all(math.isfinite(v) for v in (*snap.position_ned, *snap.velocity_ned)):
            return None, "no position from the autopilot"
        age = now - snap.position_time_s if math.isfinite(snap.position_time_s) else math.inf
        if not age <= STALE_TELEMETRY_S:
            return None, f"telemetry {age:.2f} s old"
        measured = snap.position_time_s - self.rules.link_latency_s
        return Sample(snap.position_ned, snap.velocity_ned, measured), ""

    async def _take(
        self,
        vp: PlannedViewpoint,
        origin: float,
        feed: _TelemetryFeed,
        firing: list[asyncio.Task[None]],
    ) -> None:
        """Decide on every sample (and when asked to be woken) until fired or missed."""
        lag = self.measured_lag_s
        window = trigger_window(origin, vp.t_viewpoint, lag, self.rules)
        due = _Due(vp, origin, window, lag)
        self._taking = due
        while True:
            now = self._clock.monotonic()
            if now < feed.resync_until:
                await feed.wait(feed.resync_until)
                continue
            sample, why = self._sample(now)
            decision = decide(vp, sample, now, window, self.rules, why)
            if decision.action == "wait":
                await feed.wait(decision.until)
                continue
            self._taking = None  # decided: a stop from here on cannot make it missed
            if decision.action == "fire":
                assert decision.method is not None
                if decision.method == "crossing":
                    self.lag_samples.append(now + self.rules.latency_s - origin - vp.t_viewpoint)
                firing.append(
                    asyncio.create_task(self._fire(due, decision.method, decision.reason))
                )
                # Let the command go out before the next viewpoint is looked at.
                await asyncio.sleep(0)
                return
            self._missed(due, decision.reason, now)
            return

    def _missed_at_stop(self, source: TrajectoryClockSource, origin: float) -> None:
        """The survey stopped while a viewpoint was due (its planned time plus lag had
        come): that picture can no longer be taken, so it is recorded missed with the
        reason. Viewpoints not yet due get no record: the survey ended before them."""
        taking, self._taking = self._taking, None
        now = self._clock.monotonic()
        if taking is None or now < taking.window.fallback_at:
            return
        detail = getattr(source, "stop_detail", "") or getattr(
            source.stop_reason, "value", source.stop_reason
        )
        reason = f"the survey stopped ({detail}) before it could fire"
        stalls = [gap for when, gap in self.stalls if now - when <= 1.0]
        if stalls:
            reason = f"daemon or link stalled {max(stalls):.2f} s, then {reason}"
        self._missed(taking, reason, now)

    async def _wait_or_stopped(
        self, waiting: Awaitable[object], source: TrajectoryClockSource
    ) -> bool:
        """True when ``waiting`` finished; False if the streamer stopped abnormally first."""
        wait_task = asyncio.ensure_future(waiting)
        stop_task = asyncio.ensure_future(source.stopped.wait())
        try:
            while True:
                done, _ = await asyncio.wait(
                    {wait_task, stop_task}, return_when=asyncio.FIRST_COMPLETED
                )
                if wait_task in done:
                    wait_task.result()
                    return True
                if not self._stopped_abnormally(source):
                    await wait_task  # completed: keep to the schedule
                    return True
                return False
        finally:
            for task in (wait_task, stop_task):
                if not task.done():
                    task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await wait_task

    @staticmethod
    def _stopped_abnormally(source: TrajectoryClockSource) -> bool:
        reason = source.stop_reason
        return reason is not None and getattr(reason, "value", reason) != "completed"

    def _offsets(self, vp: PlannedViewpoint, position: Vector3) -> tuple[float, float]:
        if not all(math.isfinite(v) for v in position):
            return math.nan, math.nan
        return geo.lane_offsets(vp.frame, position)

    def _emit(self, event: TriggerEvent) -> None:
        self.events.append(event)
        notify(self._on_trigger, event, log, "trigger recorder")

    def _event(
        self,
        due: _Due,
        fired_by: FiredBy,
        fired: float,
        exposure: float,
        outcome: tuple[bool | None, str, float],
        reason: str,
        utc: float | None = None,
        snap: TelemetrySnapshot | None = None,
    ) -> TriggerEvent:
        """The record of one viewpoint: ``snap`` (default: the latest telemetry) measured
        at ``exposure`` (the command at ``fired``); ``outcome`` is the ack (accepted,
        result, ack latency)."""
        at = exposure if math.isfinite(exposure) else fired
        snap = self._vehicle.telemetry if snap is None else snap
        position, velocity, speed, age = measured_state(snap, at, self.rules.link_latency_s)
        along, across = self._offsets(due.vp, position)
        accepted, result, ack_latency_s = outcome
        return TriggerEvent(
            index=due.vp.index,
            backend=self.backend.name,
            fired_by=fired_by,
            t_viewpoint=due.vp.t_viewpoint,
            t_fire_planned=due.window.fallback_at - due.origin,
            t_fire_actual=fired - due.origin,
            t_exposure=exposure - due.origin,
            fired_monotonic_s=fired,
            fired_utc_s=self._utc() if utc is None else utc,
            position_ned=position,
            velocity_ned=velocity,
            speed=speed,
            telemetry_age_s=age,
            accepted=accepted,
            result=result,
            ack_latency_s=ack_latency_s,
            viewpoint_ned=due.vp.position_ned,
            planned_velocity_ned=due.vp.velocity_ned,
            along_m=along,
            across_m=across,
            lag_s=due.lag,
            reason=reason,
        )

    def _missed(self, due: _Due, reason: str, now: float) -> None:
        log.warning("viewpoint %d missed: %s", due.vp.index, reason)
        outcome = (False, f"missed: {reason}", math.nan)
        self._emit(self._event(due, "missed", now, math.nan, outcome, reason))

    async def _fire(self, due: _Due, method: FiredBy, reason: str) -> None:
        index = due.vp.index
        fired = self._clock.monotonic()
        utc = self._utc()
        self._unmatched.append(index)
        acked_at: list[float] = []

        async def command() -> tuple[bool | None, str]:
            try:
                return await self.backend.fire(index)
            finally:
                acked_at.append(self._clock.monotonic())

        sending = asyncio.ensure_future(command())
        # The picture is taken latency_s after the command: that is the instant whose
        # position and speed matter (coverage and blur), so measure it then.
        exposure = fired + self.rules.latency_s
        await self._clock.sleep_until(exposure)
        measured_at = self._vehicle.telemetry
        try:
            accepted, result = await sending
        except VehicleError as error:
            accepted, result = False, f"failed: {error}"
            log.warning("trigger %d failed: %s", index, error)
        ack_latency_s = (acked_at[0] if acked_at else self._clock.monotonic()) - fired
        outcome = (accepted, result, ack_latency_s)
        self._emit(self._event(due, method, fired, exposure, outcome, reason, utc, measured_at))

    async def _collect_feedback(self) -> None:
        stream = self.backend.feedback()
        if stream is None:
            return
        async for message, seq, time_usec in stream:
            index = self._unmatched.pop(0) if self._unmatched else None
            item = TriggerFeedback(index, message, seq, time_usec, self._clock.monotonic())
            self.feedback.append(item)
            notify(self._on_feedback, item, log, "trigger feedback recorder")
