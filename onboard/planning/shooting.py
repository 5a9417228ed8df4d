"""Exact re-shoot: turn an optimiser's approximate pieces into ones that hit every waypoint.

Solvers stop at a tolerance; integrated open-loop from the start over hundreds of seconds,
a 1e-8 thrust error would drift by centimetres. Each leg is therefore re-shot with the
least-norm thrust correction that lands on the waypoint with the planned velocity, then
clipped back into the thrust set. The leg's correction only has to absorb one leg's error,
so nothing accumulates. The planner and the limit solver (:mod:`onboard.planning.reference`)
share this one correction.

Every leg's end map is computed for all legs at once, and a correction that lands inside
the thrust ball skips the clip; the walk from leg to leg, which must start each leg from
the state the previous one really reached, keeps the leg-by-leg least-squares solve and
its arithmetic, so the thrusts are the same to the last bit.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from onboard.planning.dynamics import ThrustBall, ThrustSet, piece_factors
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
    ranges = leg_piece_ranges(waypoint_piece_index)
    if not ranges:
        return u
    legs = _LegMaps(k, dt, ranges)
    r = problem.r0.astype(float).copy()
    v = problem.v0.astype(float).copy()
    for leg, (first, stop) in enumerate(ranges):
        pos, vel = legs.coeff[leg, 0, : stop - first], legs.coeff[leg, 1, : stop - first]
        c = legs.coeff[leg, :, : stop - first]  # 2 x pieces
        rho, decay = legs.rho[leg], legs.decay[leg]
        for _ in range(2):
            acc = u[first:stop] + g
            rhs = np.array(
                [
                    targets_r[leg] - (r + rho * v + pos @ acc),
                    targets_v[leg] - (decay * v + vel @ acc),
                ]
            )
            delta, *_ = np.linalg.lstsq(c, rhs, rcond=None)  # least-norm: pieces x 3
            corrected = u[first:stop] + delta
            u[first:stop] = (
                corrected if _inside(thrust_set, corrected) else thrust_set.clip(corrected, g)
            )
        acc = u[first:stop] + g
        r = r + rho * v + pos @ acc
        v = decay * v + vel @ acc
    return u


def _inside(thrust_set: ThrustSet, thrust: FloatArray) -> bool:
    """True if ``thrust_set.clip`` would return ``thrust`` unchanged: a cheap test that
    spares the re-shoot most clips (a plain ball only)."""
    if (
        not isinstance(thrust_set, ThrustBall)
        or thrust_set.tan_tilt is not None
        or (thrust_set.min_thrust_up > 0.0)
    ):
        return False
    return bool(np.max(np.einsum("ij,ij->i", thrust, thrust)) <= thrust_set.u_max**2)


class _LegMaps:
    """Every leg's end map (:func:`dynamics.leg_end_map`, the same arithmetic), padded to the
    longest leg (a padding piece has zero length: it moves nothing)."""

    def __init__(self, k: float, dt: FloatArray, ranges: list[tuple[int, int]]) -> None:
        counts = np.array([stop - first for first, stop in ranges])
        width = int(np.max(counts))
        self.piece = np.full((len(ranges), width), -1)
        for leg, (first, stop) in enumerate(ranges):
            self.piece[leg, : stop - first] = np.arange(first, stop)
        real = self.piece >= 0
        h = np.where(real, dt[np.maximum(self.piece, 0)], 0.0)
        e, p1, p2 = piece_factors(k, h)
        pos = np.empty_like(h)
        vel = np.empty_like(h)
        to_r = np.zeros(len(ranges))
        to_v = np.ones(len(ranges))
        for j in range(width - 1, -1, -1):  # leg_end_map's backward walk, all legs at once
            pos[:, j] = p2[:, j] + to_r * p1[:, j]
            vel[:, j] = to_v * p1[:, j]
            to_r = p1[:, j] + to_r * e[:, j]
            to_v = to_v * e[:, j]
        self.rho, self.decay = to_r, to_v  # a leg's end (r, v) per unit start velocity
        self.coeff = np.stack((pos, vel), axis=1)  # (L, 2, width)
