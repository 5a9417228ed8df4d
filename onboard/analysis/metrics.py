"""Post-flight numbers from arrays: pure functions, no I/O, no message types.

Times are UNIX seconds unless a name says trajectory time (``t_traj``). Every statistic is
NaN (never an exception) when there is nothing to compute it from, because a report on a
truncated or aborted flight must still come out, with the missing numbers shown as such.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

SETPOINT_GAP_S = 0.040
"""A setpoint interval above this is a gap: two 50 Hz periods, where PX4's offboard
position controller starts extrapolating a stale target."""


def _flat(values: ArrayLike) -> FloatArray:
    return np.asarray(values, dtype=float).reshape(-1)


def _known(values: ArrayLike | None) -> FloatArray:
    """The finite values, flat: NaN marks a sample that was not known."""
    flat = _flat(values if values is not None else [])
    return flat[np.isfinite(flat)]


@dataclass(frozen=True)
class ErrorStats:
    """Size of an error signal: RMS, 95th percentile and maximum of its magnitude."""

    n: int
    rms: float
    p95: float
    max: float
    t_max: float
    """When the maximum happened (the time axis of the input; NaN if empty)."""


def error_stats(magnitude: ArrayLike, times: ArrayLike | None = None) -> ErrorStats:
    """RMS, p95 and max of non-negative magnitudes; NaN entries (no data) are skipped."""
    values = _flat(magnitude)
    stamp = _flat(times) if times is not None else np.arange(values.size, dtype=float)
    if stamp.shape != values.shape:
        raise ValueError(f"times has {stamp.size} entries for {values.size} values")
    keep = np.isfinite(values)
    values, stamp = values[keep], stamp[keep]
    if values.size == 0:
        return ErrorStats(0, math.nan, math.nan, math.nan, math.nan)
    i = int(np.argmax(values))
    return ErrorStats(
        n=int(values.size),
        rms=float(np.sqrt(np.mean(values**2))),
        p95=float(np.percentile(values, 95.0)),
        max=float(values[i]),
        t_max=float(stamp[i]),
    )


def zero_order_hold(t_query: ArrayLike, t_samples: ArrayLike, values: ArrayLike) -> FloatArray:
    """The last sample at or before each query time (NaN before the first sample).

    A setpoint is in force from the moment it is sent until the next one replaces it, so
    comparing the vehicle with its setpoint means holding, not interpolating.
    """
    tq, ts = _flat(t_query), _flat(t_samples)
    vs = np.asarray(values, dtype=float)
    if vs.shape[0] != ts.size:
        raise ValueError(f"{vs.shape[0]} values for {ts.size} sample times")
    out = np.full((tq.size, *vs.shape[1:]), np.nan)
    if ts.size == 0:
        return out
    order = np.argsort(ts, kind="stable")
    ts, vs = ts[order], vs[order]
    k = np.searchsorted(ts, tq, side="right") - 1
    ok = k >= 0
    out[ok] = vs[k[ok]]
    return out


def interpolate(t_query: ArrayLike, t_samples: ArrayLike, values: ArrayLike) -> FloatArray:
    """Linear interpolation of (N, D) samples at the query times; NaN outside their span."""
    tq, ts = _flat(t_query), _flat(t_samples)
    vs = np.asarray(values, dtype=float)
    if vs.shape[0] != ts.size:
        raise ValueError(f"{vs.shape[0]} values for {ts.size} sample times")
    vs2 = vs.reshape(ts.size, -1)
    out = np.full((tq.size, vs2.shape[1]), np.nan)
    if ts.size == 0:
        return out.reshape((tq.size, *vs.shape[1:]))
    order = np.argsort(ts, kind="stable")
    ts, vs2 = ts[order], vs2[order]
    inside = (tq >= ts[0]) & (tq <= ts[-1])
    for d in range(vs2.shape[1]):
        out[inside, d] = np.interp(tq[inside], ts, vs2[:, d])
    return out.reshape((tq.size, *vs.shape[1:]))


def trajectory_origin(t_traj: ArrayLike, send_time: ArrayLike, duration_s: float) -> float:
    """UNIX time of trajectory time 0, from the setpoints that tracked the trajectory.

    The streamer samples the trajectory at deadlines ``origin + t``; each send is a little
    late, never early, so the median of ``send - t`` over the tracking setpoints is the
    origin plus the typical lateness (sub-millisecond), robust to the odd late send. Pre-roll
    setpoints (``t == 0``) and those held at the end (``t == duration``) carry no timing.
    """
    t, s = _flat(t_traj), _flat(send_time)
    tracking = (t > 0.0) & (t < duration_s) & np.isfinite(s)
    if not np.any(tracking):
        return math.nan
    return float(np.median(s[tracking] - t[tracking]))


@dataclass(frozen=True)
class Gap:
    start: float
    """UNIX time of the setpoint before the gap."""
    length_s: float


@dataclass(frozen=True)
class StreamHealth:
    """The setpoint stream as PX4 received it (send times; the link adds its own jitter)."""

    count: int
    duration_s: float
    rate_hz: float
    p50_interval_s: float
    p99_interval_s: float
    max_interval_s: float
    gap_threshold_s: float
    gaps: tuple[Gap, ...]
    max_late_s: float
    """Worst send behind its deadline (from the recorded lateness), NaN if not recorded."""


def stream_health(
    send_times: ArrayLike,
    late_s: ArrayLike | None = None,
    gap_threshold_s: float = SETPOINT_GAP_S,
) -> StreamHealth:
    """Rate, interval percentiles and gaps of a setpoint stream."""
    if not (math.isfinite(gap_threshold_s) and gap_threshold_s > 0.0):
        raise ValueError(f"gap_threshold_s must be > 0 s, got {gap_threshold_s}")
    times = np.sort(_known(send_times))
    late = _known(late_s)
    max_late = float(late.max()) if late.size else math.nan
    if times.size < 2:
        return StreamHealth(
            int(times.size),
            0.0,
            math.nan,
            math.nan,
            math.nan,
            math.nan,
            gap_threshold_s,
            (),
            max_late,
        )
    intervals = np.diff(times)
    duration = float(times[-1] - times[0])
    gaps = tuple(
        Gap(start=float(times[i]), length_s=float(intervals[i]))
        for i in np.flatnonzero(intervals > gap_threshold_s)
    )
    return StreamHealth(
        count=int(times.size),
        duration_s=duration,
        rate_hz=(times.size - 1) / duration if duration > 0 else math.nan,
        p50_interval_s=float(np.percentile(intervals, 50.0)),
        p99_interval_s=float(np.percentile(intervals, 99.0)),
        max_interval_s=float(intervals.max()),
        gap_threshold_s=gap_threshold_s,
        gaps=gaps,
        max_late_s=max_late,
    )


def state_durations(
    transitions: Sequence[tuple[float, str, str]], end_time: float
) -> dict[str, float]:
    """Seconds spent in each state, from ``(time, from_state, to_state)`` transitions.

    The state before the first transition is not counted (the file does not say when it
    began); the last state runs until ``end_time`` (the last thing recorded), unless that
    is before it was entered.
    """
    durations: dict[str, float] = {}
    ordered = sorted(transitions, key=lambda item: item[0])
    for k, (t, _from, to) in enumerate(ordered):
        until = ordered[k + 1][0] if k + 1 < len(ordered) else end_time
        if not math.isfinite(until):
            until = t
        durations[to] = durations.get(to, 0.0) + max(0.0, until - t)
    return durations


def blur_px(speed_m_s: ArrayLike, shutter_s: float, gsd_m: float) -> FloatArray:
    """Motion blur in pixels: the ground distance swept during the exposure over the GSD."""
    if not (math.isfinite(shutter_s) and shutter_s > 0.0):
        raise ValueError(f"shutter_s must be > 0 s, got {shutter_s}")
    if not (math.isfinite(gsd_m) and gsd_m > 0.0):
        raise ValueError(f"gsd_m must be > 0 m/px, got {gsd_m}")
    return np.asarray(speed_m_s, dtype=float) * shutter_s / gsd_m


def shutter_from_v_blur(v_blur: float, gsd_m: float, max_blur_px: float) -> float:
    """Invert ``v_blur = rho / (G_x T_s)`` (``G_x = 1 / GSD``) for the exposure time."""
    for name, value in (("v_blur", v_blur), ("gsd_m", gsd_m), ("max_blur_px", max_blur_px)):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{name} must be > 0, got {value}")
    return max_blur_px * gsd_m / v_blur


def settle_time(
    times: ArrayLike, positions: ArrayLike, target: ArrayLike, radius_m: float, after: float
) -> float:
    """First time at or after ``after`` from which the position stays within ``radius_m``
    of ``target`` until the end of the samples (NaN if it never settles)."""
    t = _flat(times)
    p = np.asarray(positions, dtype=float).reshape(-1, 3)
    if t.size != p.shape[0]:
        raise ValueError(f"{t.size} times for {p.shape[0]} positions")
    keep = t >= after
    t, p = t[keep], p[keep]
    if t.size == 0:
        return math.nan
    inside = np.linalg.norm(p - np.asarray(target, dtype=float), axis=1) <= radius_m
    if not inside[-1]:
        return math.nan
    outside = np.flatnonzero(~inside)
    first = 0 if outside.size == 0 else int(outside[-1]) + 1
    return float(t[first])


@dataclass(frozen=True)
class BatteryUse:
    start_percent: float
    end_percent: float
    start_voltage_v: float
    end_voltage_v: float

    @property
    def used_percent(self) -> float:
        return self.start_percent - self.end_percent


def battery_use(percent: ArrayLike, voltage_v: ArrayLike | None = None) -> BatteryUse:
    """Charge at the first and last known sample (unknown samples, NaN, are skipped)."""
    pct = _known(percent)
    volts = _known(voltage_v)
    start = float(pct[0]) if pct.size else math.nan
    end = float(pct[-1]) if pct.size else math.nan
    return BatteryUse(
        start_percent=start,
        end_percent=end,
        start_voltage_v=float(volts[0]) if volts.size else math.nan,
        end_voltage_v=float(volts[-1]) if volts.size else math.nan,
    )


def match_feedback(
    trigger_times: ArrayLike, feedback_times: ArrayLike, window_s: float = 2.0
) -> list[int | None]:
    """For each trigger, the index of the feedback that confirms it (or None).

    Feedback is taken in order: each trigger gets the first unused feedback that arrives
    after it and within ``window_s`` (the autopilot answers in milliseconds; a confirmation
    later than that belongs to no trigger we can vouch for).
    """
    triggers, feedback = _flat(trigger_times), _flat(feedback_times)
    order = np.argsort(feedback, kind="stable")
    used = np.zeros(feedback.size, dtype=bool)
    matches: list[int | None] = []
    for t in triggers:
        found: int | None = None
        for j in order:
            if used[j] or feedback[j] < t - 1e-3:
                continue
            if feedback[j] - t <= window_s:
                found = int(j)
            break
        if found is not None:
            used[found] = True
        matches.append(found)
    return matches


@dataclass(frozen=True)
class LagEstimate:
    """How far the vehicle trails its setpoints, measured on the flight itself."""

    lag_s: float
    """The time shift that best aligns the flown positions with the setpoint positions."""
    rms_m: float
    """Position error against the setpoints shifted by ``lag_s``."""
    rms_unshifted_m: float
    """... and against the setpoints as sent (what the tracking error reports)."""
    n: int


def _check_lag_search(max_lag_s: float, step_s: float, trim_keep: float) -> None:
    if not (math.isfinite(max_lag_s) and max_lag_s > 0.0):
        raise ValueError(f"max_lag_s must be > 0 s, got {max_lag_s}")
    if not (math.isfinite(step_s) and 0.0 < step_s <= max_lag_s):
        raise ValueError(f"step_s must be in (0, max_lag_s], got {step_s}")
    if not (math.isfinite(trim_keep) and 0.0 < trim_keep <= 1.0):
        raise ValueError(f"trim_keep must be in (0, 1], got {trim_keep}")


def _known_positions(times: ArrayLike, positions: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """The samples whose time and position are both known."""
    t = _flat(times)
    p = np.asarray(positions, dtype=float).reshape(-1, 3)
    if t.size != p.shape[0]:
        raise ValueError("times and positions differ in length")
    keep = np.isfinite(t) & np.all(np.isfinite(p), axis=1)
    return t[keep], p[keep]


def _parabola_minimum(values: FloatArray, k: int, step: float) -> float:
    """Offset of the minimum of the parabola through grid points k-1, k, k+1 (0 at an
    edge or where they do not curve upwards)."""
    if not 0 < k < values.size - 1:
        return 0.0
    a, b, c = values[k - 1], values[k], values[k + 1]
    curvature = a - 2.0 * b + c
    return float(0.5 * step * (a - c) / curvature) if curvature > 0.0 else 0.0


def best_lag(
    t_vehicle: ArrayLike,
    p_vehicle: ArrayLike,
    t_setpoint: ArrayLike,
    p_setpoint: ArrayLike,
    max_lag_s: float = 2.0,
    step_s: float = 0.01,
    trim_keep: float = 0.8,
) -> LagEstimate:
    """The lag ``tau`` in [0, ``max_lag_s``] minimising the mean square of
    ``p_vehicle(t) - p_setpoint(t - tau)`` (setpoints interpolated linearly in time) over
    the best ``trim_keep`` of the samples: a gust or a manoeuvre the vehicle could not
    follow is an error no time shift explains, and must not pull the lag towards it.

    A first-order follower lags a ramp by its time constant, and PX4 at survey speed is
    close to one: this is the number a time-fired camera would need, and the one a
    position-fired camera makes unnecessary. The grid minimum is refined by a parabola
    through its neighbours. NaN when the samples do not overlap."""
    _check_lag_search(max_lag_s, step_s, trim_keep)
    tv, pv = _known_positions(t_vehicle, p_vehicle)
    ts, ps = _known_positions(t_setpoint, p_setpoint)
    nan = LagEstimate(math.nan, math.nan, math.nan, 0)
    if ts.size < 2 or tv.size < 2:
        return nan
    order = np.argsort(ts, kind="stable")
    ts, ps = ts[order], ps[order]
    lags = np.arange(0.0, max_lag_s + step_s / 2, step_s)
    # Only the vehicle samples every candidate shift can compare: one set for all.
    inside = (tv - lags[-1] >= ts[0]) & (tv <= ts[-1])
    tv, pv = tv[inside], pv[inside]
    if tv.size < 2:
        return nan

    def squared(lag: float) -> FloatArray:
        shifted = np.column_stack([np.interp(tv - lag, ts, ps[:, d]) for d in range(3)])
        return np.asarray(np.sum((pv - shifted) ** 2, axis=1), dtype=float)

    def rms(lag: float) -> float:
        return float(np.sqrt(np.mean(squared(lag))))

    keep_n = max(2, int(tv.size * trim_keep))

    def cost(lag: float) -> float:
        return float(np.mean(np.partition(squared(lag), keep_n - 1)[:keep_n]))

    values = np.array([cost(lag) for lag in lags])
    k = int(np.argmin(values))
    best = float(lags[k]) + _parabola_minimum(values, k, step_s)
    return LagEstimate(lag_s=best, rms_m=rms(best), rms_unshifted_m=rms(0.0), n=int(tv.size))
