"""The 50 Hz setpoint loop: absolute deadlines, PX4's pre-roll, and the rules that stop it.

Why each rule:

- Deadlines are ``t0 + k * period`` on a monotonic clock, never ``sleep(period)`` after the
  work, so the rate does not drift with the work's duration. A deadline missed by more than
  a period is skipped (and counted): bursting the missed setpoints would hand PX4 a run of
  stale targets in a few milliseconds.
- PX4 refuses OFFBOARD unless setpoints have been arriving for more than a second, so the
  first ``preroll_s`` stream ``sample(0)`` (the hover point) before ``offboard.start()``;
  the trajectory clock starts at the first deadline after PX4 acknowledged the switch.
- The loop stops at once, for good, when the flight mode leaves OFFBOARD (a pilot took over
  or PX4 failed safe: never fight either) or when telemetry is silent longer than
  ``telemetry_timeout_s`` (the link may be gone; PX4 would re-enter OFFBOARD by itself the
  moment setpoints reach it again, and a loop that kept running would by then be pointing
  far ahead). A stopped streamer never sends again; a new mission builds a new one.
- The loop's own stall stops it the same way: a wake-up ``stall_timeout_s`` or more past
  its deadline (the process was frozen, a Jetson throttled or swapped) means PX4 went that
  long without a setpoint and has likely failed safe; resuming on the grid would hand it a
  target far from where the vehicle now is. The stall is checked before anything else on
  that wake-up, so the reason names it, not the stale telemetry it leaves behind.
- After a stop the vehicle is commanded to HOLD, retried until the autopilot acknowledges,
  except when the mode left OFFBOARD: then a pilot or PX4's own failsafe has the vehicle,
  and commanding HOLD would be fighting them (``hold_on_mode_left`` overrides this).
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import itertools
import logging
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import SupportsFloat

from onboard.vehicle.checks import require_positive
from onboard.vehicle.clock import MonotonicClock
from onboard.vehicle.protocol import (
    PILOT_MODES,
    Clock,
    FlightMode,
    TelemetrySnapshot,
    Trajectory,
    Vector3,
    Vehicle,
    VehicleError,
)

log = logging.getLogger(__name__)


class StopReason(enum.Enum):
    COMPLETED = "completed"
    MODE_LEFT_OFFBOARD = "mode_left_offboard"
    TELEMETRY_SILENT = "telemetry_silent"
    LOOP_STALLED = "loop_stalled"
    ABORTED = "aborted"
    ERROR = "error"


class StreamerError(VehicleError):
    """The streamer refused to start; nothing was sent."""


class StreamerState(enum.Enum):
    IDLE = "idle"
    PREROLL = "preroll"
    STARTING = "starting"  # offboard.start() sent, pre-roll setpoints continue
    TRACKING = "tracking"
    STOPPED = "stopped"


# --------------------------------------------------------------------------------------
# Pure pieces: deadline grid, period statistics, stop rules.
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DeadlineGrid:
    """Deadlines ``t0 + k * period``; late wake-ups move forward on the grid, never burst."""

    t0: float
    period: float

    def deadline(self, k: int) -> float:
        return self.t0 + k * self.period

    def lateness(self, k: int, now: float) -> float:
        """How long deadline ``k`` has been missed at ``now`` (negative: still ahead)."""
        return now - self.deadline(k)

    def catch_up(self, k: int, now: float) -> tuple[int, int]:
        """``(k', missed)``: deadline ``k`` still stands unless it was missed by more than a
        period; then every passed deadline is dropped (counted) and ``k'`` is the next one
        in the future, so a stall never turns into a burst of stale setpoints."""
        if now - self.deadline(k) <= self.period:
            return k, 0
        upcoming = math.floor((now - self.t0) / self.period + 1e-9) + 1
        return upcoming, upcoming - k


@dataclass(frozen=True)
class PeriodStats:
    """Intervals between consecutive setpoint sends (seconds)."""

    period_s: float
    sent: int
    p50_s: float
    p99_s: float
    max_s: float
    min_s: float
    mean_s: float
    gaps: int  # intervals longer than two periods
    missed_deadlines: int  # deadlines skipped by the catch-up rule: setpoints never sent
    max_lateness_s: float  # worst send time after its deadline
    #: The most deadlines skipped in one go: a hole in the stream is skipped setpoints, not
    #: late ones (a deadline missed by more than a period is dropped), so lateness alone
    #: would not show it.
    longest_skip: int = 0


def _percentile(sorted_values: Sequence[float], q: float) -> float:
    """Linear-interpolated percentile of an ascending sequence (q in [0, 100])."""
    if not sorted_values:
        return math.nan
    pos = (len(sorted_values) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(sorted_values) - 1)
    return sorted_values[lo] + (sorted_values[hi] - sorted_values[lo]) * (pos - lo)


def period_stats(
    send_times: Sequence[float],
    period: float,
    missed_deadlines: int = 0,
    lateness: Sequence[float] = (),
    longest_skip: int = 0,
) -> PeriodStats:
    intervals = sorted(b - a for a, b in itertools.pairwise(send_times))
    nan = math.nan
    return PeriodStats(
        period_s=period,
        sent=len(send_times),
        p50_s=_percentile(intervals, 50.0),
        p99_s=_percentile(intervals, 99.0),
        max_s=intervals[-1] if intervals else nan,
        min_s=intervals[0] if intervals else nan,
        mean_s=sum(intervals) / len(intervals) if intervals else nan,
        gaps=sum(1 for dt in intervals if dt > 2.0 * period),
        missed_deadlines=missed_deadlines,
        max_lateness_s=max(lateness) if lateness else nan,
        longest_skip=longest_skip,
    )


@dataclass(frozen=True)
class StopRules:
    telemetry_timeout_s: float = 0.5
    #: CURRENT_MODE shows OFFBOARD within ~70 ms of the ack; where PX4 refuses that stream,
    #: HEARTBEAT's 1 Hz shows it up to a second after.
    offboard_confirm_timeout_s: float = 3.0
    #: Deadlines missed for this long stop the loop (its own stall; PX4 fails safe after 1 s).
    stall_timeout_s: float = 0.5


def check_stall(
    grid: DeadlineGrid, k: int, now: float, last_tick_s: float, rules: StopRules
) -> tuple[StopReason, str] | None:
    """The loop's own stall: woken at ``now`` for deadline ``k``, last awake at ``last_tick_s``.

    Deadlines missed for ``stall_timeout_s`` or more stop the stream; the length reported is
    the time the loop did not run (what PX4 went without a setpoint), not just the lateness.
    """
    late = grid.lateness(k, now)
    if late < rules.stall_timeout_s:
        return None
    return (
        StopReason.LOOP_STALLED,
        f"setpoint loop stalled {now - last_tick_s:.2f} s "
        f"(deadlines missed for {late:.2f} s, limit {rules.stall_timeout_s:g} s)",
    )


@dataclass
class OffboardWatch:
    """What the mode rule knows: the mode before we asked, and when PX4 acknowledged."""

    initial_mode: FlightMode
    start_requested: bool = False
    ack_time_s: float | None = None
    confirmed: bool = False


def check_stop(
    snapshot: TelemetrySnapshot, now: float, watch: OffboardWatch, rules: StopRules
) -> tuple[StopReason, str] | None:
    """The stop rules, on a telemetry snapshot; updates ``watch.confirmed``."""
    last = snapshot.last_telemetry_s
    if not math.isfinite(last) or now - last > rules.telemetry_timeout_s:
        silent = "ever" if not math.isfinite(last) else f"{now - last:.3f} s"
        return StopReason.TELEMETRY_SILENT, f"no telemetry for {silent}"
    mode = snapshot.flight_mode
    if watch.ack_time_s is None:
        # Pre-roll: the vehicle is not ours yet. If anyone changes its mode now, a pilot is
        # acting; taking it into OFFBOARD a moment later would be fighting them.
        if mode != watch.initial_mode and not (
            watch.start_requested and mode == FlightMode.OFFBOARD
        ):
            return (
                StopReason.MODE_LEFT_OFFBOARD,
                f"mode changed from {watch.initial_mode.value} to {mode.value} before OFFBOARD",
            )
        return None
    if watch.confirmed:
        if mode != FlightMode.OFFBOARD:
            return StopReason.MODE_LEFT_OFFBOARD, f"flight mode is now {mode.value}"
        return None
    if mode == FlightMode.OFFBOARD:
        watch.confirmed = True
        return None
    changed_since_ack = math.isfinite(snapshot.flight_mode_time_s) and (
        snapshot.flight_mode_time_s > watch.ack_time_s
    )
    if changed_since_ack and mode != watch.initial_mode:
        return StopReason.MODE_LEFT_OFFBOARD, f"flight mode went to {mode.value}, not OFFBOARD"
    if now - watch.ack_time_s > rules.offboard_confirm_timeout_s:
        return (
            StopReason.MODE_LEFT_OFFBOARD,
            f"OFFBOARD acknowledged but telemetry still shows {mode.value} after "
            f"{rules.offboard_confirm_timeout_s:g} s",
        )
    return None


# --------------------------------------------------------------------------------------
# Records and results.
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StreamedSetpoint:
    """One setpoint as sent: for the recorder (MCAP) and the tracking analysis."""

    seq: int
    phase: str  # "preroll" or "track"
    t_traj: float  # trajectory time sampled (0 during the pre-roll)
    position: Vector3
    velocity: Vector3
    acceleration: Vector3  # thrust acceleration u + g (= v' + k v with drag): PX4's feed-forward
    yaw_deg: float
    deadline_s: float  # monotonic
    sent_monotonic_s: float
    sent_utc_s: float


@dataclass(frozen=True)
class HoldOutcome:
    commanded: bool  # False when the policy left the vehicle to the pilot / PX4
    acked: bool
    attempts: int
    acked_at_s: float | None  # monotonic
    last_error: str | None


@dataclass(frozen=True)
class StreamResult:
    reason: StopReason
    detail: str
    stopped_at_s: float  # monotonic
    t_traj_at_stop: float
    stats: PeriodStats
    hold: HoldOutcome


SetpointRecorder = Callable[[StreamedSetpoint], None]
StopListener = Callable[[StopReason, str], None]


def _vec3(values: Iterable[SupportsFloat], what: str) -> Vector3:
    x, y, z = (float(v) for v in values)
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise ValueError(f"{what} is not finite: {(x, y, z)}")
    return (x, y, z)


def _sample(trajectory: Trajectory, t: float) -> tuple[Vector3, Vector3, Vector3]:
    s = trajectory.sample(t)
    return (
        _vec3(s.position, "position"),
        _vec3(s.velocity, "velocity"),
        _vec3(s.acceleration, "acceleration"),
    )


Stop = tuple[StopReason, str]


def start_refusal(
    snap: TelemetrySnapshot, now: float, p0: Vector3, rules: StopRules, max_offset_m: float
) -> str | None:
    """Why streaming must not start from ``snap`` (None: it may): stale telemetry, a
    vehicle on the ground or disarmed, a pilot's mode, or a trajectory starting too far."""
    last = snap.last_telemetry_s
    if not math.isfinite(last) or now - last > rules.telemetry_timeout_s:
        return "no fresh telemetry: will not start streaming blind"
    if not snap.armed or not snap.in_air:
        return "the vehicle must be armed and in the air (take off first)"
    if snap.flight_mode in PILOT_MODES or snap.flight_mode == FlightMode.OFFBOARD:
        return (
            f"vehicle is in {snap.flight_mode.value}: not taking it from the pilot "
            "(expected HOLD after take-off)"
        )
    position = snap.position_ned
    offset = math.dist(p0, position) if all(math.isfinite(c) for c in position) else math.inf
    if offset > max_offset_m:
        return (
            f"trajectory starts {offset:.2f} m from the vehicle "
            f"(limit {max_offset_m:g} m): plan from the measured hover point"
        )
    return None


@dataclass
class _Run:
    """One flight's loop state: the grid, the deadline index, the OFFBOARD watch."""

    trajectory: Trajectory
    duration: float
    yaw_deg: float
    watch: OffboardWatch
    grid: DeadlineGrid
    preroll_ticks: int
    last_tick_s: float
    k: int = 0
    t_traj: float = 0.0
    start_task: asyncio.Task[None] | None = None


# --------------------------------------------------------------------------------------
# The streamer.
# --------------------------------------------------------------------------------------


class SetpointStreamer:
    """Flies one trajectory through OFFBOARD; one instance, one flight, never restarted."""

    def __init__(
        self,
        vehicle: Vehicle,
        *,
        clock: Clock | None = None,
        rate_hz: float = 50.0,
        preroll_s: float = 1.2,
        rules: StopRules | None = None,
        hold_timeout_s: float = 60.0,
        hold_retry_s: float = 0.5,
        hold_on_mode_left: bool = False,
        max_start_offset_m: float = 3.0,
        on_setpoint: SetpointRecorder | None = None,
        on_stop: StopListener | None = None,
        utc: Callable[[], float] = time.time,
    ) -> None:
        if not (math.isfinite(rate_hz) and 2.0 < rate_hz <= 200.0):
            raise ValueError(f"rate_hz: must be in (2, 200] Hz (PX4 needs > 2 Hz), got {rate_hz}")
        if not (math.isfinite(preroll_s) and preroll_s > 1.0):
            raise ValueError(f"preroll_s: must be > 1 s (PX4 needs a second), got {preroll_s}")
        require_positive("s", hold_timeout_s=hold_timeout_s, hold_retry_s=hold_retry_s)
        require_positive("m", max_start_offset_m=max_start_offset_m)
        self._vehicle = vehicle
        self._clock: Clock = clock if clock is not None else MonotonicClock()
        self.period = 1.0 / rate_hz
        self.preroll_s = preroll_s
        self.rules = rules if rules is not None else StopRules()
        self.hold_timeout_s = hold_timeout_s
        self.hold_retry_s = hold_retry_s
        self.hold_on_mode_left = hold_on_mode_left
        self._hold_policy = HoldPolicy(hold_timeout_s, hold_retry_s, hold_on_mode_left)
        self.max_start_offset_m = max_start_offset_m
        self._on_setpoint = on_setpoint
        self._on_stop = on_stop
        self._utc = utc

        self.state = StreamerState.IDLE
        self.stop_reason: StopReason | None = None
        self.stop_detail = ""
        self.tracking_started = asyncio.Event()
        self.stopped = asyncio.Event()
        self.tracking_origin_s: float | None = None  # monotonic time of trajectory t = 0
        self._used = False
        self._abort_detail: str | None = None
        self._send_times: list[float] = []
        self._lateness: list[float] = []
        self._missed = 0
        self._longest_skip = 0
        self._seq = 0
        self._recorder_errors = 0
        self._due_s: float | None = None  # the deadline the loop is waiting for

    # -- what others read -------------------------------------------------------------

    def stats(self) -> PeriodStats:
        return period_stats(
            self._send_times, self.period, self._missed, self._lateness, self._longest_skip
        )

    def trajectory_time(self, now: float | None = None) -> float | None:
        """Trajectory time at monotonic ``now`` (None before tracking started)."""
        if self.tracking_origin_s is None:
            return None
        return (self._clock.monotonic() if now is None else now) - self.tracking_origin_s

    def stalled(self, now: float | None = None) -> bool:
        """True while the running loop is ``stall_timeout_s`` or more past its deadline: it
        will stop on the stall when it next wakes, so others (the daemon's tracking-error
        watch) must not judge the stale state it leaves first."""
        if self._due_s is None or self.stop_reason is not None:
            return False
        now = self._clock.monotonic() if now is None else now
        return now - self._due_s >= self.rules.stall_timeout_s

    @property
    def sent(self) -> int:
        return len(self._send_times)

    def abort(self, detail: str = "aborted by the daemon") -> None:
        """Stop at the next tick (at most one period away); the vehicle is put in HOLD."""
        if self._abort_detail is None:
            self._abort_detail = detail

    # -- the loop -----------------------------------------------------------------------

    async def run(self, trajectory: Trajectory, yaw_deg: float | None = None) -> StreamResult:
        """Fly ``trajectory``: pre-roll, OFFBOARD, track, then HOLD (or hand over) on the
        first stop rule. StreamerError, with nothing sent, if it cannot start safely."""
        if self._used:
            raise StreamerError("a streamer flies once; build a new one for a new flight")
        self._used = True
        run = self._prepare(trajectory, yaw_deg)
        self.state = StreamerState.PREROLL
        try:
            reason, detail = await self._loop(run)
        except asyncio.CancelledError:
            self._latch_stop(StopReason.ABORTED, "streamer task cancelled")
            await self._settle_start(run.start_task)
            with contextlib.suppress(VehicleError, asyncio.TimeoutError):
                await asyncio.wait_for(self._vehicle.stop_offboard(), timeout=self.hold_retry_s * 4)
            raise
        except Exception as error:  # a bug or a fake misbehaving: still stop safely
            log.exception("setpoint streamer failed")
            reason, detail = StopReason.ERROR, f"{type(error).__name__}: {error}"
        stopped_at = self._clock.monotonic()
        self._latch_stop(reason, detail)
        await self._settle_start(run.start_task)
        hold = await hold_after_stop(self._vehicle, self._clock, reason, self._hold_policy)
        return StreamResult(
            reason=reason,
            detail=detail,
            stopped_at_s=stopped_at,
            t_traj_at_stop=run.t_traj,
            stats=self.stats(),
            hold=hold,
        )

    def _prepare(self, trajectory: Trajectory, yaw_deg: float | None) -> _Run:
        """The flight's plan, or StreamerError if starting would not be safe."""
        snap = self._vehicle.telemetry
        now = self._clock.monotonic()
        duration = float(trajectory.duration)
        if not (math.isfinite(duration) and duration >= 0.0):
            raise StreamerError(f"trajectory duration is not usable: {duration}")
        try:
            p0, _, _ = _sample(trajectory, 0.0)
        except ValueError as error:
            raise StreamerError(f"trajectory start: {error}") from None
        refusal = start_refusal(snap, now, p0, self.rules, self.max_start_offset_m)
        if refusal is not None:
            raise StreamerError(refusal)
        if yaw_deg is None:
            yaw_deg = snap.yaw_deg if math.isfinite(snap.yaw_deg) else 0.0
        grid = DeadlineGrid(self._clock.monotonic(), self.period)
        return _Run(
            trajectory=trajectory,
            duration=duration,
            yaw_deg=float(yaw_deg),
            watch=OffboardWatch(initial_mode=snap.flight_mode),
            grid=grid,
            preroll_ticks=math.ceil(self.preroll_s / self.period),
            last_tick_s=grid.t0,
        )

    async def _loop(self, run: _Run) -> Stop:
        while True:
            stop = await self._tick(run)
            if stop is not None:
                return stop

    async def _tick(self, run: _Run) -> Stop | None:
        """One deadline: wait for it, check the stop rules, send; a stop ends the flight."""
        self._due_s = run.grid.deadline(run.k)
        await self._clock.sleep_until(self._due_s)
        now = self._clock.monotonic()
        stall = check_stall(run.grid, run.k, now, run.last_tick_s, self.rules)
        if stall is not None:
            return stall
        run.last_tick_s = now
        run.k, missed = run.grid.catch_up(run.k, now)
        if missed:
            self._missed += missed
            self._longest_skip = max(self._longest_skip, missed)
            return None  # sleep to the next future deadline instead of sending late
        deadline = run.grid.deadline(run.k)
        stop = self._check(run, now, deadline)
        if stop is None:
            stop = await self._send_due(run, deadline)
        if stop is None:
            if run.start_task is None and run.k >= run.preroll_ticks:
                self.state = StreamerState.STARTING
                run.watch.start_requested = True
                run.start_task = asyncio.create_task(self._vehicle.start_offboard())
            run.k += 1
        return stop

    def _check(self, run: _Run, now: float, deadline: float) -> Stop | None:
        """OFFBOARD's ack (tracking starts on this deadline), an abort, the stop rules."""
        task = run.start_task
        if task is not None and task.done() and run.watch.ack_time_s is None:
            failure = task.exception()
            if failure is not None:
                return StopReason.ERROR, f"offboard start failed: {failure}"
            run.watch.ack_time_s = now
            self.tracking_origin_s = deadline
            self.state = StreamerState.TRACKING
            self.tracking_started.set()
        if self._abort_detail is not None:
            return StopReason.ABORTED, self._abort_detail
        return check_stop(self._vehicle.telemetry, now, run.watch, self.rules)

    async def _send_due(self, run: _Run, deadline: float) -> Stop | None:
        """The setpoint of this deadline (the hover point during the pre-roll)."""
        if self.tracking_origin_s is not None:
            run.t_traj = min(deadline - self.tracking_origin_s, run.duration)
            phase = "track"
        else:
            run.t_traj, phase = 0.0, "preroll"
        try:
            position, velocity, acceleration = _sample(run.trajectory, run.t_traj)
        except ValueError as error:
            return StopReason.ERROR, f"trajectory at t={run.t_traj:.3f} s: {error}"
        try:
            await self._send(
                phase, run.t_traj, position, velocity, acceleration, run.yaw_deg, deadline
            )
        except VehicleError as error:
            return StopReason.ERROR, f"setpoint send failed: {error}"
        if phase == "track" and run.t_traj >= run.duration:
            return StopReason.COMPLETED, f"trajectory flown ({run.duration:.2f} s)"
        return None

    # -- internals ----------------------------------------------------------------------

    def _latch_stop(self, reason: StopReason, detail: str) -> None:
        if self.stop_reason is not None:
            return
        self.stop_reason, self.stop_detail = reason, detail
        self.state = StreamerState.STOPPED
        self.stopped.set()
        log.info("setpoint streamer stopped: %s (%s)", reason.value, detail)
        if self._on_stop is not None:
            try:
                self._on_stop(reason, detail)
            except Exception:
                log.exception("stop listener failed")

    async def _send(
        self,
        phase: str,
        t_traj: float,
        position: Vector3,
        velocity: Vector3,
        acceleration: Vector3,
        yaw_deg: float,
        deadline: float,
    ) -> None:
        # The one gate every setpoint passes: a stopped streamer must never send again.
        if self.stop_reason is not None:
            raise AssertionError("setpoint after stop")
        await self._vehicle.send_setpoint(position, velocity, acceleration, yaw_deg)
        # Timed once the link has it: a send that was held up counts as late.
        sent_at = self._clock.monotonic()
        self._send_times.append(sent_at)
        self._lateness.append(sent_at - deadline)
        record = StreamedSetpoint(
            seq=self._seq,
            phase=phase,
            t_traj=t_traj,
            position=position,
            velocity=velocity,
            acceleration=acceleration,
            yaw_deg=yaw_deg,
            deadline_s=deadline,
            sent_monotonic_s=sent_at,
            sent_utc_s=self._utc(),
        )
        self._seq += 1
        if self._on_setpoint is not None:
            try:
                self._on_setpoint(record)
            except Exception:
                # The recorder's policy (abort or continue) is the daemon's; never the loop's.
                self._recorder_errors += 1
                if self._recorder_errors == 1:
                    log.exception("setpoint recorder failed (further failures counted only)")

    async def _settle_start(self, start_task: asyncio.Task[None] | None) -> None:
        """Wait for an offboard.start() in flight: commanding HOLD before it lands could be
        undone by a late OFFBOARD switch."""
        if start_task is None:
            return
        with contextlib.suppress(Exception, asyncio.CancelledError):
            await asyncio.wait_for(asyncio.shield(start_task), timeout=self.hold_timeout_s)


@dataclass(frozen=True)
class HoldPolicy:
    """After a stop: HOLD retried every ``retry_s`` for ``timeout_s``; a mode left for a
    pilot or PX4's failsafe is left alone unless ``on_mode_left``."""

    timeout_s: float
    retry_s: float
    on_mode_left: bool


async def hold_after_stop(
    vehicle: Vehicle, clock: Clock, reason: StopReason, policy: HoldPolicy
) -> HoldOutcome:
    """Command HOLD until acknowledged (or release the vehicle to whoever took it)."""
    if reason == StopReason.MODE_LEFT_OFFBOARD and not policy.on_mode_left:
        # The pilot or PX4's failsafe has the vehicle: end our (and the link's own)
        # setpoints without touching the mode.
        try:
            await asyncio.wait_for(vehicle.release_offboard(), timeout=policy.timeout_s)
        except (VehicleError, asyncio.TimeoutError) as error:
            log.error("could not release offboard after a take-over: %s", error)
            return HoldOutcome(False, False, 0, None, str(error) or "timeout")
        return HoldOutcome(False, False, 0, None, None)
    give_up = clock.monotonic() + policy.timeout_s
    attempts = 0
    last_error: str | None = None
    while True:
        attempts += 1
        try:
            await vehicle.stop_offboard()
        except VehicleError as error:
            last_error = str(error)
            log.warning("HOLD after stop not acknowledged (attempt %d): %s", attempts, error)
        else:
            return HoldOutcome(True, True, attempts, clock.monotonic(), last_error)
        if clock.monotonic() + policy.retry_s > give_up:
            log.error("HOLD never acknowledged after %d attempts", attempts)
            return HoldOutcome(True, False, attempts, None, last_error)
        await clock.sleep_until(clock.monotonic() + policy.retry_s)
