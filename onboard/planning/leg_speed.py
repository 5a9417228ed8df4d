"""The speed bounds in force on each leg, and at each knot, for every solver.

``PlanningProblem.v_max_horizontal`` bounds the whole flight; ``v_max_horizontal_legs`` adds a
bound per leg (the leg into waypoint ``i``), so a survey can cruise its lanes under the
camera's blur limit and sprint the transits where no picture is taken. A knot between two
legs (a waypoint) belongs to both and takes the tighter bound. Over a constant-thrust piece
the velocity runs straight between its knot velocities, so a bound held at the knots of a leg
holds on all of it (:mod:`onboard.planning.dynamics`). ``v_max_vertical_legs`` bounds
``|v_d|`` per leg the same way (0: a level lane, flown at its pictures' altitude).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from onboard.planning.legs import LegLayout, leg_piece_ranges
from onboard.planning.problem import FloatArray, PlanningProblem

SPEED_RTOL = 1e-6  # the verifier's relative tolerance on speeds
SPEED_ATOL_M_S = 1e-6  # and an absolute one, for a bound of 0 (a level leg)


def leg_bound(problem: PlanningProblem, waypoint: int) -> float | None:
    """The horizontal speed bound on the leg into ``waypoint`` (None: none)."""
    bound = math.inf if problem.v_max_horizontal is None else problem.v_max_horizontal
    if problem.v_max_horizontal_legs is not None:
        bound = min(bound, float(problem.v_max_horizontal_legs[waypoint]))
    return bound if math.isfinite(bound) else None


def knot_horizontal_bounds(problem: PlanningProblem, layout: LegLayout) -> FloatArray | None:
    """The horizontal speed bound at each of the layout's ``n_pieces + 1`` knots (``inf``:
    none), or None when no knot has one."""
    global_bound = math.inf if problem.v_max_horizontal is None else problem.v_max_horizontal
    bounds = _knot_bounds(problem.v_max_horizontal_legs, layout, global_bound)
    return bounds if np.isfinite(bounds).any() else None


def knot_vertical_bounds(problem: PlanningProblem, layout: LegLayout) -> FloatArray | None:
    """The bound on ``|v_d|`` at each knot from ``v_max_vertical_legs`` (``inf``: none), or
    None without any (the vertical box ``v_max_up`` / ``v_max_down`` applies as always)."""
    if problem.v_max_vertical_legs is None:
        return None
    return _knot_bounds(problem.v_max_vertical_legs, layout, math.inf)


def _knot_bounds(legs: FloatArray | None, layout: LegLayout, base: float) -> FloatArray:
    bounds = np.full(layout.n_pieces + 1, base)
    if legs is not None:
        first = 1 if layout.starts_on_first_waypoint else 0
        per = layout.pieces_per_leg
        for leg in range(layout.n_legs):
            span = slice(leg * per, (leg + 1) * per + 1)
            bounds[span] = np.minimum(bounds[span], legs[first + leg])
    return bounds


def leg_speed_failures(
    problem: PlanningProblem, knot_velocities: FloatArray, waypoint_piece_index: Sequence[int]
) -> list[str]:
    """The legs whose knots fly faster than their own horizontal or vertical bound (one line
    each)."""
    v = np.asarray(knot_velocities, dtype=float).reshape(-1, 3)
    first = 0 if waypoint_piece_index and waypoint_piece_index[0] >= 0 else 1
    failures = []
    for legs, name, what in _checked(problem, v):
        for offset, (lo, hi) in enumerate(leg_piece_ranges(waypoint_piece_index)):
            bound = float(legs[first + offset])
            speed = float(np.max(what[lo : hi + 1]))
            if not _within(np.array(speed), np.array(bound)).all():
                failures.append(
                    f"{_NAMES[name]} speed {speed:.7g} m/s on the leg into waypoint "
                    f"{first + offset} exceeds {name}[{first + offset}] = {bound:g}"
                )
    return failures


_NAMES = {"v_max_horizontal_legs": "horizontal", "v_max_vertical_legs": "vertical"}


def _checked(problem: PlanningProblem, v: FloatArray) -> list[tuple[FloatArray, str, FloatArray]]:
    """(per-leg bounds, their name, the speed they bound at each velocity) of the problem."""
    checked = []
    if problem.v_max_horizontal_legs is not None:
        checked.append(
            (problem.v_max_horizontal_legs, "v_max_horizontal_legs", np.hypot(v[:, 0], v[:, 1]))
        )
    if problem.v_max_vertical_legs is not None:
        checked.append((problem.v_max_vertical_legs, "v_max_vertical_legs", np.abs(v[:, 2])))
    return checked


def _within(speed: FloatArray, bound: FloatArray) -> NDArray[np.bool_]:
    return np.asarray(speed <= bound * (1.0 + SPEED_RTOL) + SPEED_ATOL_M_S, dtype=np.bool_)


def sampled_leg_speed_failures(
    problem: PlanningProblem, times: FloatArray, velocities: FloatArray, waypoint_times: FloatArray
) -> list[str]:
    """:func:`leg_speed_failures` for a trajectory known by samples: a sample at time ``t``
    belongs to the leg of the first waypoint reached at or after ``t``."""
    if len(waypoint_times) != problem.n_waypoints:
        return []
    v = np.asarray(velocities, dtype=float).reshape(-1, 3)
    leg = np.searchsorted(np.asarray(waypoint_times, dtype=float), np.asarray(times), "left")
    inside = leg < problem.n_waypoints
    clipped = np.minimum(leg, problem.n_waypoints - 1)
    failures = []
    for legs, name, speed in _checked(problem, v):
        over = inside & ~_within(speed, legs[clipped])
        if over.any():
            j = int(np.flatnonzero(over)[0])
            failures.append(
                f"{_NAMES[name]} speed {speed[j]:.7g} m/s on the leg into waypoint "
                f"{int(leg[j])} exceeds {name}[{int(leg[j])}] = {float(legs[leg[j]]):g}"
            )
    return failures
