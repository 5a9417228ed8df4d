"""The paper's smoothing: one 4th-order polynomial per leg between waypoints.

Each polynomial matches the planned position and velocity at both ends of its leg and the
planned position at the leg's mid-time, so the camera still fires where it should; the
price is that the thrust it needs is no longer bounded by ``u_max``. ``verify_sampled``
reports how much it needs, so the operator decides with the number in front of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import overload

import numpy as np

from onboard.planning.problem import FloatArray, PlanningProblem
from onboard.planning.trajectory import PiecewiseThrustTrajectory, TrajectorySample
from onboard.planning.verify import VerificationReport, verify_sampled

MAX_SAMPLES = 1_000_000  # verify_sampled samples of a smoothed plan: ~24 MB per array of them

# rows: p(1) - c0 - c1, p'(1) - c1, p(1/2) - c0 - c1/2 in the unknowns c2, c3, c4
_END_CONDITIONS = np.linalg.inv(np.array([[1.0, 1.0, 1.0], [2.0, 3.0, 4.0], [0.25, 0.125, 0.0625]]))


@dataclass(frozen=True)
class PolynomialTrajectory:
    """Segments ``[knot_times[j], knot_times[j + 1]]`` with quartic coefficients in s in [0, 1]."""

    knot_times: FloatArray  # (S + 1,)
    coefficients: FloatArray  # (S, 5, 3): position = sum_i c_i s^i
    waypoint_times_s: FloatArray
    drag_per_s: float = 0.0  # the airframe's, so sample() gives the thrust acceleration

    @property
    def duration(self) -> float:
        return float(self.knot_times[-1])

    @property
    def waypoint_times(self) -> FloatArray:
        return self.waypoint_times_s

    @overload
    def sample(self, t: float) -> TrajectorySample: ...
    @overload
    def sample(self, t: FloatArray) -> TrajectorySample: ...

    def sample(self, t: float | FloatArray) -> TrajectorySample:
        """State at ``t`` (clamped); from the end on the vehicle holds (acceleration 0).

        The acceleration is the thrust acceleration ``p'' + k p'`` the rotors must give.
        """
        scalar = np.ndim(t) == 0
        raw = np.atleast_1d(np.asarray(t, dtype=float))
        times = np.clip(raw, 0.0, self.duration)
        n_seg = self.coefficients.shape[0]
        j = np.clip(np.searchsorted(self.knot_times, times, side="right") - 1, 0, n_seg - 1)
        length = (self.knot_times[j + 1] - self.knot_times[j])[:, None]
        s = (times - self.knot_times[j])[:, None] / np.maximum(length, 1e-12)
        c = self.coefficients[j]  # (n, 5, 3)
        position = c[:, 0] + s * (c[:, 1] + s * (c[:, 2] + s * (c[:, 3] + s * c[:, 4])))
        velocity = (c[:, 1] + s * (2 * c[:, 2] + s * (3 * c[:, 3] + s * 4 * c[:, 4]))) / length
        acceleration = (2 * c[:, 2] + s * (6 * c[:, 3] + s * 12 * c[:, 4])) / length**2
        # the thrust acceleration u + g = v' + k v (TrajectorySample), not the kinematic v'
        acceleration = acceleration + self.drag_per_s * velocity
        acceleration = np.where((raw >= self.duration)[:, None], 0.0, acceleration)
        if scalar:
            return TrajectorySample(position[0], velocity[0], acceleration[0])
        return TrajectorySample(position, velocity, acceleration)


def smooth(trajectory: PiecewiseThrustTrajectory) -> PolynomialTrajectory:
    """Fit the quartics between consecutive waypoints (and from the start to the first)."""
    wp_times = trajectory.waypoint_times
    ends = [float(x) for x in wp_times if x > 0.0]
    knots = np.array([0.0, *ends])
    if knots.size < 2 or np.any(np.diff(knots) <= 0.0):
        raise ValueError("smoothing needs strictly increasing waypoint times")
    at = trajectory.sample(knots)
    mid = trajectory.sample(0.5 * (knots[:-1] + knots[1:])).position
    length = np.diff(knots)[:, None]
    c0 = at.position[:-1]
    c1 = at.velocity[:-1] * length
    # velocity at the end of a segment from the left (sample() at a knot gives the next piece,
    # but velocity is continuous, so either side is the same)
    rhs = np.stack(
        [at.position[1:] - c0 - c1, at.velocity[1:] * length - c1, mid - c0 - 0.5 * c1], axis=1
    )  # (S, 3 conditions, 3 axes)
    c234 = np.einsum("ij,sjk->sik", _END_CONDITIONS, rhs)
    coefficients = np.concatenate([c0[:, None], c1[:, None], c234], axis=1)
    return PolynomialTrajectory(
        knot_times=knots,
        coefficients=coefficients,
        waypoint_times_s=np.asarray(wp_times, dtype=float),
        drag_per_s=trajectory.drag_per_s,
    )


def smooth_and_verify(
    problem: PlanningProblem, trajectory: PiecewiseThrustTrajectory, *, dt: float = 0.005
) -> tuple[PolynomialTrajectory, VerificationReport]:
    """The smoothed trajectory and the verifier's report of the thrust it needs, sampled
    every ``dt`` up to :data:`MAX_SAMPLES` samples (a 1e6 s plan at 5 ms asked for 2e8 of
    them, gigabytes; a plan under MAX_SAMPLES x dt, 5000 s by default, keeps ``dt``)."""
    smoothed = smooth(trajectory)
    return smoothed, verify_sampled(
        problem, smoothed, dt=max(dt, float(trajectory.duration) / MAX_SAMPLES)
    )
