"""Exact re-shoot: turn an optimiser's approximate pieces into ones that hit every waypoint.

Solvers stop at a tolerance; integrated open-loop from the start over hundreds of seconds,
a 1e-8 thrust error would drift by centimetres. Each leg is therefore re-shot from the
state the previous leg really reached, with the least-norm thrust correction that lands on
the waypoint with the planned velocity, then clipped back into the thrust set. The leg's
correction only has to absorb one leg's error, so nothing accumulates. The planner and the
limit solver (:mod:`onboard.planning.reference`) share this one correction.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from onboard.planning.dynamics import ThrustSet, leg_end_map
from onboard.planning.legs import leg_piece_ranges
from onboard.planning.problem import FloatArray, PlanningProblem

__all__ = ["reshoot"]


def reshoot(
    problem: PlanningProblem,
    dt: FloatArray,
    thrust: FloatArray,
    waypoint_piece_index: Sequence[int],
    leg_end_velocities: FloatArray,
    thrust_set: ThrustSet,
) -> FloatArray:
    """Thrusts corrected leg by leg so each leg ends on its waypoint at the given velocity.

    ``leg_end_velocities`` (L x 3) are the optimiser's velocities at the ends of the legs of
    ``waypoint_piece_index`` (the last one is replaced by the problem's end velocity). A leg's
    end state is linear in its thrusts (:func:`dynamics.leg_end_map`, exact with drag), so the
    least-norm correction is one small least-squares solve; a second pass absorbs what
    clipping back into ``thrust_set`` undid.
    """
    g = np.asarray(problem.gravity, dtype=float)
    k = problem.drag_per_s
    dt = np.asarray(dt, dtype=float).reshape(-1)
    targets_r = problem.waypoints[[i for i, p in enumerate(waypoint_piece_index) if p >= 0]]
    targets_v = np.array(leg_end_velocities, dtype=float, copy=True).reshape(-1, 3)
    targets_v[-1] = problem.v_end
    u = thrust_set.clip(np.asarray(thrust, dtype=float).reshape(-1, 3), g)
    r = problem.r0.astype(float).copy()
    v = problem.v0.astype(float).copy()
    for leg, (first, stop) in enumerate(leg_piece_ranges(waypoint_piece_index)):
        rho, decay, pos_coeff, vel_coeff = leg_end_map(k, dt[first:stop])
        c = np.vstack((pos_coeff, vel_coeff))  # 2 x pieces
        for _ in range(2):
            acc = u[first:stop] + g
            r_end = r + rho * v + pos_coeff @ acc
            v_end = decay * v + vel_coeff @ acc
            rhs = np.vstack((targets_r[leg] - r_end, targets_v[leg] - v_end))
            delta, *_ = np.linalg.lstsq(c, rhs, rcond=None)  # least-norm: pieces x 3
            u[first:stop] = thrust_set.clip(u[first:stop] + delta, g)
        acc = u[first:stop] + g
        r = r + rho * v + pos_coeff @ acc
        v = decay * v + vel_coeff @ acc
    return u
