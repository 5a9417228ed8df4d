"""How a problem's waypoints become legs, pieces and knots, shared by every solver.

The SOCP warm start, the NLP, the exact re-shoot and the verifier must agree on which knot
is which waypoint; deriving the layout once from the problem keeps them from drifting apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from onboard.planning.problem import FloatArray, PlanningProblem


@dataclass(frozen=True)
class LegLayout:
    """Legs between consecutive path points, each split into ``pieces_per_leg`` pieces.

    ``path_points`` is the start position followed by the waypoints when the vehicle does not
    start on the first waypoint, otherwise just the waypoints. Knot ``k`` is the state at the
    start of piece ``k``; knot ``(l + 1) * pieces_per_leg`` ends leg ``l``.
    """

    path_points: FloatArray  # (L + 1, 3)
    pieces_per_leg: int
    starts_on_first_waypoint: bool

    @property
    def n_legs(self) -> int:
        return int(self.path_points.shape[0] - 1)

    @property
    def n_pieces(self) -> int:
        return self.n_legs * self.pieces_per_leg

    @property
    def leg_displacements(self) -> FloatArray:
        return np.diff(self.path_points, axis=0)

    @property
    def waypoint_piece_index(self) -> tuple[int, ...]:
        ends = [(leg + 1) * self.pieces_per_leg - 1 for leg in range(self.n_legs)]
        return tuple([-1, *ends]) if self.starts_on_first_waypoint else tuple(ends)

    @property
    def speed_bounded_knots(self) -> tuple[int, ...]:
        """Knots at waypoints whose speed is free (the start and end velocities are given)."""
        return tuple((leg + 1) * self.pieces_per_leg for leg in range(self.n_legs - 1))

    @property
    def leg_of_piece(self) -> np.ndarray:
        return np.repeat(np.arange(self.n_legs), self.pieces_per_leg)


def make_layout(problem: PlanningProblem, switching_points: int | None = None) -> LegLayout:
    k = problem.switching_points if switching_points is None else switching_points
    if k < 0:
        raise ValueError("switching_points must be >= 0")
    on_first = problem.starts_on_first_waypoint
    points = problem.waypoints if on_first else np.vstack([problem.r0, problem.waypoints])
    return LegLayout(path_points=np.asarray(points, dtype=float), pieces_per_leg=k + 1,
                     starts_on_first_waypoint=on_first)


def axis_acceleration(problem: PlanningProblem, direction: FloatArray) -> float:
    """Largest acceleration available both ways along ``direction`` within the thrust ball.

    ``|±a d - g| <= u_max`` for both signs; the min-thrust-up bound also limits how steeply
    the vehicle may push along a vertical direction.
    """
    g = problem.gravity
    g_norm2 = float(g @ g)
    dg = abs(float(direction @ g))
    a = -dg + math.sqrt(dg * dg + problem.u_max**2 - g_norm2)
    if problem.min_thrust_up > 0.0 and abs(direction[2]) > 1e-12:
        # -u_z = g_z - a d_z >= m for both signs
        a = min(a, (float(g[2]) - problem.min_thrust_up) / abs(float(direction[2])))
    return max(a, 1e-6)


def leg_time_estimates(problem: PlanningProblem, layout: LegLayout) -> FloatArray:
    """A physically scaled guess of each leg's minimum time (s).

    Only the ratios matter to the SOCP (one global scale is optimised), so a speed profile
    along the polyline with corner-speed limits is enough: it gives long cruise legs and
    sharp turns their fair share of time.
    """
    points = layout.path_points
    disp = np.diff(points, axis=0)
    length = np.linalg.norm(disp, axis=1)
    unit = disp / length[:, None]
    n_legs = layout.n_legs
    accel = np.array([axis_acceleration(problem, unit[i]) for i in range(n_legs)])
    cap = problem.v_max / np.max(np.abs(unit), axis=1)
    # speed limit at each path point
    limit = np.empty(n_legs + 1)
    limit[0] = float(np.linalg.norm(problem.v0))
    limit[-1] = float(np.linalg.norm(problem.v_end))
    for i in range(1, n_legs):
        cos_turn = float(np.clip(unit[i - 1] @ unit[i], -1.0, 1.0))
        corner = min(cap[i - 1], cap[i]) * max(0.1, math.sqrt(max(0.0, (1.0 + cos_turn) / 2.0)))
        limit[i] = corner if problem.v_blur is None else min(corner, problem.v_blur)
    speed = limit.copy()
    for i in range(1, n_legs + 1):
        speed[i] = min(speed[i], math.sqrt(speed[i - 1] ** 2 + 2.0 * accel[i - 1] * length[i - 1]))
    for i in range(n_legs - 1, -1, -1):
        speed[i] = min(speed[i], math.sqrt(speed[i + 1] ** 2 + 2.0 * accel[i] * length[i]))
    times = np.empty(n_legs)
    for i in range(n_legs):
        v1, v2, a, d = speed[i], speed[i + 1], accel[i], length[i]
        peak = min(cap[i], math.sqrt(max((2.0 * a * d + v1 * v1 + v2 * v2) / 2.0, 0.0)))
        peak = max(peak, v1, v2, 1e-3)
        ramp = (2.0 * peak * peak - v1 * v1 - v2 * v2) / (2.0 * a)
        times[i] = (peak - v1) / a + (peak - v2) / a + max(d - ramp, 0.0) / peak
    return np.maximum(times, 1e-3)
