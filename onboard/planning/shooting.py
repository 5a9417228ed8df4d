"""Exact re-shoot: turn an optimiser's approximate pieces into ones that hit every waypoint.

Solvers stop at a tolerance; integrated open-loop from the start over hundreds of seconds,
a 1e-8 thrust error would drift by centimetres. Each leg is therefore re-shot from the
state the previous leg really reached, with the least-norm thrust correction that lands on
the waypoint with the planned velocity, then clipped back into the thrust set. The leg's
correction only has to absorb one leg's error, so nothing accumulates.
"""

from __future__ import annotations

import numpy as np

from onboard.planning.legs import LegLayout
from onboard.planning.problem import FloatArray, PlanningProblem


def clip_thrust(problem: PlanningProblem, thrust: FloatArray) -> FloatArray:
    """Scale thrusts above ``u_max`` back onto the sphere and honour min_thrust_up."""
    out = np.array(thrust, dtype=float, copy=True)
    norm = np.linalg.norm(out, axis=1)
    over = norm > problem.u_max
    out[over] *= (problem.u_max / norm[over])[:, None]
    if problem.min_thrust_up > 0.0:
        out[:, 2] = np.minimum(out[:, 2], -problem.min_thrust_up)
    return out


def reshoot(
    problem: PlanningProblem,
    layout: LegLayout,
    dt: FloatArray,
    thrust: FloatArray,
    leg_end_velocities: FloatArray,
) -> FloatArray:
    """Thrusts, corrected leg by leg, so each leg ends on its waypoint at the given velocity.

    ``leg_end_velocities`` (L x 3) are the optimiser's velocities at the leg ends (the last
    one is replaced by the problem's end velocity).
    """
    per = layout.pieces_per_leg
    g = problem.gravity
    dt = np.asarray(dt, dtype=float).reshape(layout.n_legs, per)
    u = clip_thrust(problem, np.asarray(thrust, dtype=float)).reshape(layout.n_legs, per, 3)
    targets_v = np.array(leg_end_velocities, dtype=float, copy=True)
    targets_v[-1] = problem.v_end
    r = problem.r0.astype(float).copy()
    v = problem.v0.astype(float).copy()
    for leg in range(layout.n_legs):
        h = dt[leg]
        after = np.concatenate((np.cumsum(h[::-1])[::-1][1:], [0.0]))  # time left after piece
        pos_coeff = 0.5 * h * h + h * after
        total = float(np.sum(h))
        for _ in range(2):  # second pass absorbs what clipping undid
            acc = u[leg] + g
            r_end = r + v * total + pos_coeff @ acc
            v_end = v + h @ acc
            rhs = np.vstack((layout.path_points[leg + 1] - r_end, targets_v[leg] - v_end))
            c = np.vstack((pos_coeff, h))  # 2 x per
            delta, *_ = np.linalg.lstsq(c, rhs, rcond=None)  # least-norm: per x 3
            u[leg] = clip_thrust(problem, u[leg] + delta)
        acc = u[leg] + g
        r = r + v * total + pos_coeff @ acc
        v = v + h @ acc
    return u.reshape(-1, 3)
