"""How a problem's waypoints become legs, pieces and knots, shared by every solver.

The SOCP warm start, the NLP, the exact re-shoot and the verifier must agree on which knot
is which waypoint; deriving the layout once from the problem keeps them from drifting apart.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from onboard.planning.dynamics import line_acceleration, line_speed_cap
from onboard.planning.problem import FloatArray, PlanningProblem

# A cruise with drag holds at most this fraction of the terminal speed accel / k of its thrust,
# so the ramp to it takes ln(1 / (1 - 0.95)) / k = 3 / k seconds, not forever.
TERMINAL_FRACTION = 0.95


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
    def speed_bounded_waypoints(self) -> tuple[int, ...]:
        """The waypoint index of each of :attr:`speed_bounded_knots`."""
        first = 1 if self.starts_on_first_waypoint else 0
        return tuple(range(first, first + self.n_legs - 1))

    @property
    def leg_of_piece(self) -> np.ndarray:
        return np.repeat(np.arange(self.n_legs), self.pieces_per_leg)


def leg_piece_ranges(waypoint_piece_index: Sequence[int]) -> list[tuple[int, int]]:
    """Half-open piece ranges ``[first, last + 1)`` of every leg that ends on a waypoint.

    For any trajectory's ``waypoint_piece_index`` (legs of any number of pieces, as the limit
    solver and the baselines fly them); a :class:`LegLayout`'s legs are the special case of
    ``pieces_per_leg`` pieces each.
    """
    ranges: list[tuple[int, int]] = []
    previous_end = 0
    for index in waypoint_piece_index:
        if index < 0:
            continue
        ranges.append((previous_end, index + 1))
        previous_end = index + 1
    return ranges


def make_layout(problem: PlanningProblem, switching_points: int | None = None) -> LegLayout:
    k = problem.switching_points if switching_points is None else switching_points
    if k < 0:
        raise ValueError("switching_points must be >= 0")
    on_first = problem.starts_on_first_waypoint
    points = problem.waypoints if on_first else np.vstack([problem.r0, problem.waypoints])
    return LegLayout(
        path_points=np.asarray(points, dtype=float),
        pieces_per_leg=k + 1,
        starts_on_first_waypoint=on_first,
    )


def axis_acceleration(problem: PlanningProblem, direction: FloatArray) -> float:
    """Largest acceleration available both ways along ``direction`` within the thrust set.

    ``±a d - g`` must lie in the ball, the tilt cone and the min-thrust-up bound
    (:func:`dynamics.line_acceleration`).
    """
    return float(line_acceleration(problem, np.asarray(direction, dtype=float)[None, :])[0])


def axis_speed_cap(problem: PlanningProblem, direction: FloatArray) -> float:
    """Largest speed along the unit ``direction`` inside the velocity box and the xy norm.

    The vertical box is asymmetric (``v_max_up`` climbing, ``v_max_down`` descending, NED
    down positive), so the sign of ``direction[2]`` picks the bound.
    """
    return line_speed_cap(problem, direction)


def cruise_speed_cap(problem: PlanningProblem, direction: FloatArray, accel: float) -> float:
    """The speed a straight flight along ``direction`` may hold: the speed bounds, and with
    drag the speed the thrust ``accel`` can still hold against it (a little below ``accel / k``,
    which a constant-thrust piece only approaches)."""
    cap = axis_speed_cap(problem, direction)
    if problem.drag_per_s > 0.0:
        cap = min(cap, TERMINAL_FRACTION * accel / problem.drag_per_s)
    return cap


def leg_phase_estimates(problem: PlanningProblem, layout: LegLayout) -> FloatArray:
    """Each leg's guessed (ramp up, cruise, ramp down) durations in s, shape (L, 3).

    A speed profile along the polyline with corner-speed limits: every leg ramps at the
    acceleration available along it, cruises at the axis-box speed if it is long enough, and
    arrives no faster than the next corner (and ``v_blur``) allows. It is exact on a
    straight lane, which is most of a survey.
    """
    points = layout.path_points
    disp = np.diff(points, axis=0)
    length = np.linalg.norm(disp, axis=1)
    unit = disp / length[:, None]
    n_legs = layout.n_legs
    accel = line_acceleration(problem, unit)
    cap = _cruise_caps(problem, unit, accel)
    # speed limit at each path point (path point i is waypoint i - offset)
    blur = problem.waypoint_v_blur
    offset = 0 if layout.starts_on_first_waypoint else -1
    limit = np.empty(n_legs + 1)
    limit[0] = float(np.linalg.norm(problem.v0))
    limit[-1] = float(np.linalg.norm(problem.v_end))
    if n_legs > 1:
        cos_turn = np.clip(np.sum(unit[:-1] * unit[1:], axis=1), -1.0, 1.0)
        corner = np.minimum(cap[:-1], cap[1:]) * np.maximum(
            0.1, np.sqrt(np.maximum(0.0, (1.0 + cos_turn) / 2.0))
        )
        limit[1:-1] = (
            corner if blur is None else np.minimum(corner, blur[np.arange(1, n_legs) + offset])
        )
    reach = (2.0 * accel * length).tolist()
    speed = limit.tolist()
    for i in range(1, n_legs + 1):
        speed[i] = min(speed[i], math.sqrt(speed[i - 1] ** 2 + reach[i - 1]))
    for i in range(n_legs - 1, -1, -1):
        speed[i] = min(speed[i], math.sqrt(speed[i + 1] ** 2 + reach[i]))
    v1, v2 = np.asarray(speed[:-1]), np.asarray(speed[1:])
    peak = np.minimum(
        cap, np.sqrt(np.maximum((2.0 * accel * length + v1 * v1 + v2 * v2) / 2.0, 0.0))
    )
    peak = np.maximum.reduce([peak, v1, v2, np.full(n_legs, 1e-3)])
    ramp = (2.0 * peak * peak - v1 * v1 - v2 * v2) / (2.0 * accel)
    return np.stack(
        ((peak - v1) / accel, np.maximum(length - ramp, 0.0) / peak, (peak - v2) / accel), axis=1
    )


def _cruise_caps(problem: PlanningProblem, unit: FloatArray, accel: FloatArray) -> FloatArray:
    """:func:`cruise_speed_cap` of every leg direction (rows of ``unit``) at once."""
    bounds = np.where(unit >= 0.0, problem.velocity_upper, -problem.velocity_lower)
    along = np.abs(unit)
    moving = along > 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        cap = np.min(np.where(moving, bounds / np.where(moving, along, 1.0), np.inf), axis=1)
        horizontal = np.hypot(unit[:, 0], unit[:, 1])
        if problem.v_max_horizontal is not None:
            cap = np.where(
                horizontal > 1e-12, np.minimum(cap, problem.v_max_horizontal / horizontal), cap
            )
    if problem.drag_per_s > 0.0:
        cap = np.minimum(cap, TERMINAL_FRACTION * accel / problem.drag_per_s)
    result: FloatArray = cap
    return result


def leg_time_estimates(problem: PlanningProblem, layout: LegLayout) -> FloatArray:
    """A physically scaled guess of each leg's minimum time (s): its phases' sum.

    Only the ratios matter to the SOCP (one global scale is optimised), so a speed profile
    along the polyline with corner-speed limits is enough: it gives long cruise legs and
    sharp turns their fair share of time.
    """
    estimates: FloatArray = np.maximum(np.sum(leg_phase_estimates(problem, layout), axis=1), 1e-3)
    return estimates


def piece_time_estimates(problem: PlanningProblem, layout: LegLayout) -> FloatArray:
    """Piece lengths (M,) for the fixed-step SOCP: each leg's pieces follow its phases.

    Equal pieces put a thrust switch in the middle of a cruise and none where the ramp ends,
    so the SOCP must fly every leg slower than it could (measured 12 % above the free-step
    optimum on an 800-viewpoint survey); pieces that start and end with the guessed
    ramp-up, cruise and ramp-down (a phase of more than one piece split evenly, spare pieces
    to the phase whose pieces are longest) came out 4 % above it, which also halves IPOPT's
    work. A leg with fewer pieces than phases, or no clear phases, is split evenly.
    """
    phases = leg_phase_estimates(problem, layout)
    per = layout.pieces_per_leg
    total = np.maximum(np.sum(phases, axis=1), 1e-3)
    live = phases > 1e-3 * total[:, None]
    counts = live.astype(int)
    even = ~np.any(live, axis=1) | (np.sum(counts, axis=1) > per)
    rows = np.arange(len(phases))
    for _ in range(per):  # the spare pieces, one at a time, all legs at once
        share = np.where(live, phases / np.maximum(counts, 1), -1.0)
        spare = ~even & (np.sum(counts, axis=1) < per)
        counts[rows[spare], np.argmax(share[spare], axis=1)] += 1
    counts[even] = 0
    counts[even, 0] = per
    lengths = np.where(counts > 0, phases / np.maximum(counts, 1), 0.0)
    lengths[even, 0] = total[even] / per
    tau = np.repeat(lengths.ravel(), counts.ravel()).reshape(len(phases), per)
    tau *= (total / np.sum(tau, axis=1))[:, None]
    return tau.ravel()
