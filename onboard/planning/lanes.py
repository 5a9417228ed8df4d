"""Mid-lane cuts: a long survey planned as a few short problems where its optimum is known.

A lawnmower's lanes are runs of identical legs: the same direction, length and bounds. Deep
inside such a run the minimum-time trajectory is periodic. Every viewpoint is passed with
the same velocity, and every leg between two of them is flown alike. The legs couple only
through the waypoint states, so fixing that velocity at the viewpoints
:data:`LANE_MARGIN_LEGS` or more legs from a run's ends (more where drag holds the cruise,
:data:`DRAG_CRUISE_FRACTION`) cuts the survey into independent problems:

- the interior legs, all the one periodic leg flown again;
- the turns between lanes (most of them the same turn, moved), the climb to the first lane
  and the last lane's end: short problems the whole pipeline solves.

The periodic velocity and leg come from one short run of the lane solved on its own
(:func:`chunk_problem`). Where ``v_blur`` binds, the vehicle may pass a viewpoint diving or
climbing to borrow thrust. Where it does not, the periodic leg is the constant cruise at
the lane's speed cap (:func:`cruise_leg`), or just under the terminal speed where drag
holds the lane below that cap: no average velocity along the lane can be faster.

Both the whole NLP and the stitched plan are local optima. Measured against the whole NLP
on the bench's four 800-viewpoint surveys, 200-viewpoint lawnmowers and a farm block, the
stitched plan was from 4.8e-4 faster to 4.8e-4 slower, and at 800 viewpoints it took
0.2-0.6 s instead of 1.1-4.6 s (bench/planner.py). It is re-shot against the whole problem
and verified like every plan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from onboard.planning.dynamics import line_speed_cap
from onboard.planning.legs import axis_acceleration, cruise_speed_cap, make_layout
from onboard.planning.problem import FloatArray, PlanningProblem

# A viewpoint is cut only with this many identical legs on each side, where the turns hardly
# move the passage any more (the whole NLP under PX4's vertical bounds: 1e-3 m/s off the
# periodic velocity two legs from a lane's end). Measured on ten surveys: 2 and 3 legs gave
# the same times to 1e-4 (one of them 7.7e-5 over the whole NLP against 9e-6) with 3 costing
# up to 0.2 s more, and 4 legs was 3.2e-4 over on that one (a longer turn, another optimum).
LANE_MARGIN_LEGS = 2
# Legs that count as identical: direction and length to this (relative).
SAME_LEG_RTOL = 1e-9
# The short problems fly every bound pulled in by this much (relative; thrust, speeds, tilt,
# v_blur). Each is verified with 1e-7 to spare, but where one lands a few micrometres off its
# cut viewpoint (a thrust clipped on its last leg), the stitch's re-shoot corrects the next
# leg, and a lane leg that rides a bound went over it by 2e-6 (a farm block under PX4's
# limits). 1e-5 leaves room for that, at no more than 1e-5 of the time.
LANE_BOUND_MARGIN = 1e-5
# Where drag, not a speed bound, limits a lane's cruise (the daemon's PX4 SIH profile where
# v_blur does not bind: a 35 deg tilt against drag 1/s, 6.9 m/s), the optimum only ever
# approaches the terminal speed a / k. Such a lane is cut at this fraction of it: a constant
# cruise there, at most this much slower than the whole NLP's lanes (no periodic leg averages
# more than a / k), with LANE_MARGIN_LEGS legs more than the climb to it from rest takes
# (drag_ramp_m: 49 m at 6.9 m/s and 1/s). Measured on 19 lawnmowers of 200 viewpoints (drag
# 0.5-4/s, PX4's airframe, 10-45 m legs): 3.1e-3 faster to 3.3e-4 slower than the whole NLP.
# At 1 - 1e-4 one of them (drag 2/s) came out 1 % slower: its turns' SOCP warm starts needed
# a time scale of 1.66, and both routes of lane_plan stayed in that basin; at 1 - 1e-3 it
# loses 7.5e-4.
DRAG_CRUISE_FRACTION = 1.0 - 3e-4


@dataclass(frozen=True)
class Lane:
    """What makes two interior legs one problem: their geometry and their bounds."""

    direction: tuple[float, float, float]
    leg_length_m: float
    v_blur: float | None
    horizontal_leg_bound: float
    vertical_leg_bound: float
    speed: float  # min(v_blur, the line's cap): the cruise speed where v_blur does not bind
    cruise: bool  # v_blur does not bind: the periodic leg is the constant cruise
    margin_legs: int = LANE_MARGIN_LEGS  # identical legs each side of a cut, at least

    @property
    def unit(self) -> FloatArray:
        return np.array(self.direction, dtype=float)


def tightened(problem: PlanningProblem) -> PlanningProblem:
    """The problem with every bound pulled in by :data:`LANE_BOUND_MARGIN`: what the lanes
    are planned for, so that the stitched plan verifies against the problem itself."""
    shrink = 1.0 - LANE_BOUND_MARGIN

    def inner(bound: float | None) -> float | None:
        return None if bound is None else bound * shrink

    def inner_legs(bounds: FloatArray | None) -> FloatArray | None:
        return None if bounds is None else np.asarray(bounds, dtype=float) * shrink

    blur = problem.v_blur
    return replace(
        problem,
        u_max=problem.u_max * shrink,
        v_max=problem.v_max * shrink,
        v_max_up=inner(problem.v_max_up),
        v_max_down=inner(problem.v_max_down),
        v_max_horizontal=inner(problem.v_max_horizontal),
        v_blur=inner_legs(blur) if isinstance(blur, np.ndarray) else inner(blur),
        tilt_max_deg=inner(problem.tilt_max_deg),
        min_thrust_up=problem.min_thrust_up * (1.0 + LANE_BOUND_MARGIN),
        v_max_horizontal_legs=inner_legs(problem.v_max_horizontal_legs),
        v_max_vertical_legs=inner_legs(problem.v_max_vertical_legs),
    )


def _leg_bounds(problem: PlanningProblem, n_legs: int, offset: int) -> FloatArray:
    """(2, legs): each path leg's own horizontal and vertical bound (inf: none)."""
    out = np.full((2, n_legs), math.inf)
    for row, bounds in enumerate((problem.v_max_horizontal_legs, problem.v_max_vertical_legs)):
        if bounds is not None:  # entry i: the leg that ends at waypoint i
            ends = np.arange(n_legs) + 1 - offset
            out[row] = np.asarray(bounds, dtype=float)[np.clip(ends, 0, None)]
    return out


def find_cuts(problem: PlanningProblem) -> dict[int, Lane]:
    """The waypoints (by index) with :data:`LANE_MARGIN_LEGS` identical legs on each side,
    each with its lane."""
    layout = make_layout(problem)
    offset = 0 if layout.starts_on_first_waypoint else 1  # path point of waypoint 0
    disp = layout.leg_displacements
    length = np.linalg.norm(disp, axis=1)
    n_legs = len(length)
    margin = LANE_MARGIN_LEGS
    if n_legs < 2 * margin + 1 or np.any(length <= 0.0):
        return {}
    unit = disp / length[:, None]
    bounds = _leg_bounds(problem, n_legs, offset)
    blur = problem.waypoint_v_blur
    leg_blur = np.full(n_legs, -1.0)  # the bound at each leg's end waypoint (-1: none)
    if blur is not None:
        leg_blur = blur[np.arange(n_legs) + 1 - offset]
    tol = SAME_LEG_RTOL
    same = (
        (np.max(np.abs(np.diff(unit, axis=0)), axis=1) <= tol)
        & (np.abs(np.diff(length)) <= tol * length[1:])
        & np.all(bounds[:, 1:] == bounds[:, :-1], axis=0)
        & (leg_blur[1:] == leg_blur[:-1])
    )
    # path point p is cut when legs p - m .. p + m - 1 are all the same (m: the lane's margin)
    run = np.concatenate(([0], np.cumsum(~same)))

    def within_run(p: int, m: int) -> bool:
        return m <= p <= n_legs - m and run[p + m - 1] - run[p - m] == 0

    cuts: dict[int, Lane] = {}
    lanes: dict[tuple[float, ...], Lane | None] = {}
    for p in range(margin, n_legs - margin + 1):
        waypoint = p - offset
        if not 0 <= waypoint < problem.n_waypoints - 1 or not within_run(p, margin):
            continue
        key = (*np.round(unit[p], 12), round(float(length[p]), 9), *bounds[:, p], leg_blur[p])
        if key not in lanes:
            lanes[key] = _lane(problem, unit[p], float(length[p]), bounds[:, p], leg_blur[p])
        lane = lanes[key]
        if lane is not None and within_run(p, lane.margin_legs):
            cuts[waypoint] = lane
    return cuts


def drag_ramp_m(accel: float, drag_per_s: float, speed: float) -> float:
    """How far a straight flight from rest at full ``accel`` against drag ``k`` goes before it
    reaches ``speed`` (below the terminal ``accel / k``): ``v = a/k (1 - exp(-k t))``."""
    terminal = accel / drag_per_s
    return terminal * math.log(terminal / (terminal - speed)) / drag_per_s - speed / drag_per_s


def _lane(
    problem: PlanningProblem, unit: FloatArray, length: float, bounds: FloatArray, blur: float
) -> Lane | None:
    """The lane of these legs, or None where its passage speed is not known in advance
    (``v_blur`` binding close under the terminal speed that drag allows)."""
    cap = line_speed_cap(problem, unit)
    horizontal = math.hypot(float(unit[0]), float(unit[1]))
    if horizontal > 1e-12:
        cap = min(cap, float(bounds[0]) / horizontal)
    if abs(float(unit[2])) > 1e-12:
        cap = min(cap, float(bounds[1]) / abs(float(unit[2])))
    v_blur = None if blur < 0.0 else float(blur)
    cruise = v_blur is None or v_blur >= cap
    speed = cap if cruise else float(blur)
    margin = LANE_MARGIN_LEGS
    accel = axis_acceleration(problem, unit)
    if problem.drag_per_s > 0.0 and speed > cruise_speed_cap(problem, unit, accel):
        # drag, not a bound, holds the cruise: the constant one just under its terminal speed
        drag_cruise = DRAG_CRUISE_FRACTION * accel / problem.drag_per_s
        if not (drag_cruise > 0.0 and (cruise or speed >= drag_cruise)):
            return None  # v_blur binds near the terminal speed: no known periodic passage
        speed, cruise = min(speed, drag_cruise), True
        ramp = drag_ramp_m(accel, problem.drag_per_s, speed)
        margin += math.ceil(ramp / length)
    if not (math.isfinite(speed) and speed > 0.0):
        return None
    direction = (float(unit[0]), float(unit[1]), float(unit[2]))
    return Lane(
        direction, length, v_blur, float(bounds[0]), float(bounds[1]), speed, cruise, margin
    )
