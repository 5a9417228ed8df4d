"""The reference manoeuvre PX4's tracking figures were measured on, and its metrics (pure).

A straight 30 m line flown at 3 m/s with position + velocity + acceleration feed-forward:
accelerate at 3 m/s^2 to 3 m/s, cruise, and stop abruptly at the line's end (the setpoint
jumps to rest there), then hold. Measured on PX4 v1.16 SIH: lag 0.24-0.28 s, horizontal
error mean 0.73-0.77 m and p95 about 1.25 m, peak speed 3.2-3.3 m/s, overshoot 0.75-1.2 m,
3.2-3.5 s to settle within 0.5 m of the end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# Mid-points of the PX4 v1.16 measurements (what the simulator must land within 30 % of).
PX4_TRACKING = {
    "lag_s": 0.26,
    "error_mean_m": 0.75,
    "error_p95_m": 1.25,
    "peak_speed_m_s": 3.25,
    "overshoot_m": 0.975,
    "settle_s": 3.35,
}


@dataclass(frozen=True)
class LineManoeuvre:
    length_m: float = 30.0
    speed_m_s: float = 3.0
    accel_m_s2: float = 3.0

    @property
    def t_accel(self) -> float:
        return self.speed_m_s / self.accel_m_s2

    @property
    def t_end(self) -> float:
        """When the setpoint reaches the end of the line and stops."""
        d_acc = 0.5 * self.accel_m_s2 * self.t_accel**2
        return self.t_accel + (self.length_m - d_acc) / self.speed_m_s

    def along(self, t: float) -> tuple[float, float, float]:
        """(distance, speed, acceleration) along the line at ``t`` s after its start."""
        if t <= 0.0:
            return (0.0, 0.0, 0.0)
        if t < self.t_accel:
            return (0.5 * self.accel_m_s2 * t * t, self.accel_m_s2 * t, self.accel_m_s2)
        if t < self.t_end:
            d_acc = 0.5 * self.accel_m_s2 * self.t_accel**2
            return (d_acc + self.speed_m_s * (t - self.t_accel), self.speed_m_s, 0.0)
        return (self.length_m, 0.0, 0.0)


@dataclass(frozen=True)
class TrackingSample:
    """Vehicle state at ``t`` s after the line's start, expressed along/across the line."""

    t: float
    along_m: float
    across_m: float
    speed_m_s: float  # horizontal


def tracking_figures(line: LineManoeuvre, samples: list[TrackingSample]) -> dict[str, float]:
    """PX4-comparable figures: lag, error mean / p95, peak speed, overshoot, settle time.

    Errors are horizontal distances to the setpoint at the same instant, over the line and
    the 4 s after it stops; lag is the time shift that best aligns the cruise; settle is
    from the setpoint's stop to the last instant farther than 0.5 m from the end point.
    """
    if len(samples) < 10:
        raise ValueError("tracking_figures needs at least 10 samples")
    window = [s for s in samples if 0.0 <= s.t <= line.t_end + 4.0]
    errs = sorted(math.hypot(s.along_m - line.along(s.t)[0], s.across_m) for s in window)
    mean = sum(errs) / len(errs)
    p95 = errs[min(len(errs) - 1, int(0.95 * len(errs)))]
    cruise = [s for s in samples if line.t_accel + 1.0 < s.t < line.t_end - 0.5]
    best_lag, best_cost = 0.0, math.inf
    for k in range(0, 201):
        lag = k * 0.0025
        cost = sum((s.along_m - line.along(s.t - lag)[0]) ** 2 for s in cruise)
        if cost < best_cost:
            best_lag, best_cost = lag, cost
    far = [s.t for s in samples if math.hypot(s.along_m - line.length_m, s.across_m) > 0.5]
    return {
        "lag_s": best_lag,
        "error_mean_m": mean,
        "error_p95_m": p95,
        "peak_speed_m_s": max(s.speed_m_s for s in samples),
        "overshoot_m": max(s.along_m for s in samples) - line.length_m,
        "settle_s": (max(far) - line.t_end) if far else 0.0,
    }
