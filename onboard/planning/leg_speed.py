"""The horizontal speed bound in force on each leg, and at each knot, for every solver.

``PlanningProblem.v_max_horizontal`` bounds the whole flight; ``v_max_horizontal_legs`` adds a
bound per leg (the leg into waypoint ``i``), so a survey can cruise its lanes under the
camera's blur limit and sprint the transits where no picture is taken. A knot between two
legs (a waypoint) belongs to both and takes the tighter bound. Over a constant-thrust piece
the velocity runs straight between its knot velocities, so a bound held at the knots of a leg
holds on all of it (:mod:`onboard.planning.dynamics`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from onboard.planning.legs import LegLayout, leg_piece_ranges
from onboard.planning.problem import FloatArray, PlanningProblem

SPEED_RTOL = 1e-6  # the verifier's relative tolerance on speeds


def leg_bound(problem: PlanningProblem, waypoint: int) -> float | None:
    """The horizontal speed bound on the leg into ``waypoint`` (None: none)."""
    bound = math.inf if problem.v_max_horizontal is None else problem.v_max_horizontal
    if problem.v_max_horizontal_legs is not None:
        bound = min(bound, float(problem.v_max_horizontal_legs[waypoint]))
    return bound if math.isfinite(bound) else None


def knot_horizontal_bounds(problem: PlanningProblem, layout: LegLayout) -> FloatArray | None:
    """The horizontal speed bound at each of the layout's ``n_pieces + 1`` knots (``inf``:
    none), or None when no knot has one."""
    n_knots = layout.n_pieces + 1
    global_bound = math.inf if problem.v_max_horizontal is None else problem.v_max_horizontal
    bounds = np.full(n_knots, global_bound)
    legs = problem.v_max_horizontal_legs
    if legs is not None:
        first = 1 if layout.starts_on_first_waypoint else 0
        per = layout.pieces_per_leg
        for leg in range(layout.n_legs):
            span = slice(leg * per, (leg + 1) * per + 1)
            bounds[span] = np.minimum(bounds[span], legs[first + leg])
    return bounds if np.isfinite(bounds).any() else None


def leg_speed_failures(
    problem: PlanningProblem, knot_velocities: FloatArray, waypoint_piece_index: Sequence[int]
) -> list[str]:
    """The legs whose knots fly faster horizontally than their own bound (one line each)."""
    legs = problem.v_max_horizontal_legs
    if legs is None:
        return []
    v = np.asarray(knot_velocities, dtype=float).reshape(-1, 3)
    first = 0 if waypoint_piece_index and waypoint_piece_index[0] >= 0 else 1
    failures = []
    for offset, (lo, hi) in enumerate(leg_piece_ranges(waypoint_piece_index)):
        bound = float(legs[first + offset])
        speed = float(np.max(np.hypot(v[lo : hi + 1, 0], v[lo : hi + 1, 1])))
        if not speed <= bound * (1.0 + SPEED_RTOL):
            failures.append(
                f"horizontal speed {speed:.7g} m/s on the leg into waypoint {first + offset} "
                f"exceeds v_max_horizontal_legs[{first + offset}] = {bound:g}"
            )
    return failures


def sampled_leg_speed_failures(
    problem: PlanningProblem, times: FloatArray, velocities: FloatArray, waypoint_times: FloatArray
) -> list[str]:
    """:func:`leg_speed_failures` for a trajectory known by samples: a sample at time ``t``
    belongs to the leg of the first waypoint reached at or after ``t``."""
    legs = problem.v_max_horizontal_legs
    if legs is None or len(waypoint_times) != problem.n_waypoints:
        return []
    v = np.asarray(velocities, dtype=float).reshape(-1, 3)
    leg = np.searchsorted(np.asarray(waypoint_times, dtype=float), np.asarray(times), "left")
    inside = leg < problem.n_waypoints
    speed = np.hypot(v[:, 0], v[:, 1])
    over = inside & ~(speed <= legs[np.minimum(leg, problem.n_waypoints - 1)] * (1.0 + SPEED_RTOL))
    if not over.any():
        return []
    j = int(np.flatnonzero(over)[0])
    return [
        f"horizontal speed {speed[j]:.7g} m/s on the leg into waypoint {int(leg[j])} exceeds "
        f"v_max_horizontal_legs[{int(leg[j])}] = {float(legs[leg[j]]):g}"
    ]
