"""A long survey planned lane by lane (:mod:`onboard.planning.lanes`): the periodic legs
first, then the stretches between the cut viewpoints, each distinct one solved once.

The solver of a short problem is handed in (:func:`onboard.planning.pipeline.plan`'s own
attempts, without this step), so that this module decides only what to solve and how the
answers fit together.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from onboard.planning.lane_parts import (
    LANE_CHUNK_HALF,
    Flight,
    PeriodicLeg,
    Segment,
    WarmSlice,
    chunk_problem,
    chunk_velocity,
    cruise_leg,
    extended_problem,
    periodic_problem,
    segment_flight,
    segment_key,
    segment_problem,
    segments,
    stitch,
    warm_slice,
)
from onboard.planning.lanes import LANE_MARGIN_LEGS, Lane, find_cuts
from onboard.planning.problem import FloatArray, PlanningProblem
from onboard.planning.socp import SocpFailed, solve_socp
from onboard.planning.trajectory import PiecewiseThrustTrajectory

# Below this many cut viewpoints the whole NLP is the cheaper way. The lanes cost six to ten
# short solves whatever the survey's size: measured on lawnmowers of 10 viewpoints a lane,
# 0.20-0.28 s from 30 to 1000 viewpoints, against the whole NLP's 0.16 s at 100, 0.27 s at
# 200 and 1.95 s at 1000 (a cut every 0.6 viewpoints there).
LANES_MIN_CUTS = 150
# With the airframe model (drag, tilt cone) the whole NLP costs more per viewpoint, so the
# lanes pay from fewer cuts: this fraction of LANES_MIN_CUTS. Measured on the daemon's own job
# for a thermal survey (DJI H20T, 120 m x 80 m at 40 m, 216 viewpoints, PX4's SIH profile):
# its prediction re-plans have 122-144 cuts and took 5-11 s each with the whole NLP (270-400
# IPOPT iterations), 1.4-3.2 s by lanes, 35 s against 13-16 s for the job, for 0.06 % less
# flight time; on 200-viewpoint lawnmowers under the airframe 2-3.5x faster, 3e-4 under to
# 5e-4 over the whole NLP's time.
AIRFRAME_MIN_CUTS_FRACTION = 2.0 / 3.0
# A stretch is planned by the pipeline as it is. Held at a cut's passage velocity, its SOCP
# warm start needs one time scale that fits its slowest leg, and where that scale is far above
# the one the same stretch needs from rest to rest (lane_parts.extended_problem), the NLP can
# stay in the slow start's basin: a tight turn on the paper's flight needed 4.3 against 2.1,
# and came out 71 % slower than the whole NLP. Above this ratio the stretch is also solved
# from the extended problem's answer. Measured on the stretches that went well: 0.95-1.18
# (ten surveys and the daemon's own job for 336 viewpoints under PX4's airframe).
LANE_DIRECT_MAX_SCALE_RATIO = 1.5


@dataclass(frozen=True)
class ShortPlan:
    """A short problem's NLP answer and the time scale its SOCP warm start needed (how far
    the SOCP's fixed piece ratios were from the answer's: 1 is a good start)."""

    trajectory: PiecewiseThrustTrajectory
    socp_scale: float | None


# The whole pipeline on a short problem (its NLP answer, or None).
SegmentSolver = Callable[[PlanningProblem], ShortPlan | None]
# The NLP alone on a segment (:func:`lanes.segment_problem`) from a warm start.
ExactSolver = Callable[[PlanningProblem, WarmSlice], PiecewiseThrustTrajectory | None]


@dataclass(frozen=True)
class LanePlan:
    """The stitched trajectory (not yet verified) and what it took."""

    trajectory: PiecewiseThrustTrajectory
    cuts: int
    lanes: int
    solves: int


def plan_by_lanes(
    problem: PlanningProblem, solve: SegmentSolver, solve_exact: ExactSolver
) -> LanePlan | str | None:
    """The stitched plan, why there is none (a short solve that failed), or None where the
    survey has fewer mid-lane viewpoints than make them pay (:func:`_min_cuts`)."""
    cuts = find_cuts(problem)
    min_cuts = _min_cuts(problem)
    if len(cuts) < min_cuts:
        return None
    solves = [0]

    def counted(sub: PlanningProblem) -> ShortPlan | None:
        solves[0] += 1
        return solve(sub)

    def counted_exact(sub: PlanningProblem, warm: WarmSlice) -> PiecewiseThrustTrajectory | None:
        solves[0] += 1
        return solve_exact(sub, warm)

    periodic = _periodic_legs(problem, cuts, counted, counted_exact)
    velocities: dict[int, FloatArray] = {
        i: periodic[lane].velocity for i, lane in cuts.items() if lane in periodic
    }
    if len(velocities) < min_cuts:
        return f"the periodic leg of {len(set(cuts.values())) - len(periodic)} lane(s) failed"
    flights: list[Flight] = []
    solved: dict[bytes, Flight] = {}
    for segment in segments(problem, list(velocities), cuts):
        if segment.repeat is not None:
            flights.append(periodic[segment.repeat].flight())
            continue
        exact = segment_problem(problem, segment, velocities)
        key = segment_key(exact)
        if key not in solved:
            both = _next_to_drag_held(segment, cuts)
            flight = _segment_flight(problem, segment, exact, counted, counted_exact, both)
            if flight is None:
                return f"waypoints {segment.first}..{segment.last} found no NLP plan"
            solved[key] = flight
        flights.append(solved[key])
    return LanePlan(stitch(problem, flights), len(velocities), len(periodic), solves[0])


def _min_cuts(problem: PlanningProblem) -> int:
    """How many cuts make the lanes pay (:data:`LANES_MIN_CUTS`)."""
    fraction = AIRFRAME_MIN_CUTS_FRACTION if problem.has_airframe else 1.0
    return math.ceil(LANES_MIN_CUTS * fraction)


def _next_to_drag_held(segment: Segment, cuts: dict[int, Lane]) -> bool:
    """Whether the segment starts or ends at a cut of a lane that drag holds
    (:data:`lanes.DRAG_CRUISE_FRACTION`). Held there just under the terminal speed, the
    direct SOCP's phase estimates (a cruise at legs.TERMINAL_FRACTION of it, ramps without
    drag) needed a time scale of 6.8 and its NLP landed 44 % slower than the whole NLP's
    stretch (a lawnmower at drag 1/s), where the extended problem, from rest to rest, starts
    at 1.14; at drag 2/s the direct answer was the faster of the two (by 2.4e-4 overall).
    Both are solved there."""
    ends = (cuts.get(segment.first - 1), cuts.get(segment.last))
    return any(lane is not None and lane.margin_legs > LANE_MARGIN_LEGS for lane in ends)


def _segment_flight(
    problem: PlanningProblem,
    segment: Segment,
    exact: PlanningProblem,
    solve: SegmentSolver,
    solve_exact: ExactSolver,
    both: bool = False,
) -> Flight | None:
    """The pipeline on the exact segment; where its warm start was far slower than the
    extended problem's (or ``both``), also the exact NLP from the extended answer, and the
    faster."""
    candidates: list[PiecewiseThrustTrajectory] = []
    direct = solve(exact)
    if direct is not None:
        candidates.append(direct.trajectory)
    extended, first = extended_problem(problem, segment)
    if both or _slow_start(direct, extended):
        answer = solve(extended)
        count = segment.last - segment.first + 1
        warm = None if answer is None else warm_slice(answer.trajectory, first, count)
        from_extended = None if warm is None else solve_exact(exact, warm)
        if from_extended is not None:
            candidates.append(from_extended)
    if not candidates:
        return None
    best = min(candidates, key=lambda trajectory: trajectory.duration)
    return segment_flight(best, segment.first > 0)


def _slow_start(direct: ShortPlan | None, extended: PlanningProblem) -> bool:
    """Whether the direct answer may sit in its warm start's slow basin
    (:data:`LANE_DIRECT_MAX_SCALE_RATIO`); the extended problem's SOCP alone costs a few
    milliseconds."""
    if direct is None or direct.socp_scale is None:
        return True
    if direct.socp_scale <= LANE_DIRECT_MAX_SCALE_RATIO:
        # the phase estimates are optimistic (rest-to-rest scales measured 1.0-2.1), so this
        # is within the ratio of the extended problem's scale too
        return False
    try:
        rest_to_rest = solve_socp(extended).scale
    except SocpFailed:
        return True
    return direct.socp_scale > LANE_DIRECT_MAX_SCALE_RATIO * rest_to_rest


def _periodic_legs(
    problem: PlanningProblem, cuts: dict[int, Lane], solve: SegmentSolver, solve_exact: ExactSolver
) -> dict[Lane, PeriodicLeg]:
    """Each lane's periodic leg; a lane whose chunk or leg finds no NLP plan is left out."""
    out: dict[Lane, PeriodicLeg] = {}
    tried: set[Lane] = set()
    for cut, lane in sorted(cuts.items()):
        if lane in tried:
            continue
        tried.add(lane)
        if lane.cruise:
            out[lane] = cruise_leg(problem, lane)
            continue
        at = problem.waypoints[cut]
        solved = solve(chunk_problem(problem, lane, at))
        if solved is None:
            continue
        chunk = solved.trajectory
        warm = warm_slice(chunk, LANE_CHUNK_HALF + 1, 1)
        velocity = chunk_velocity(chunk, lane)
        if warm is None or velocity is None:
            continue
        leg = solve_exact(periodic_problem(problem, lane, at, velocity), warm)
        if leg is not None:
            out[lane] = PeriodicLeg(velocity, leg.dt, leg.thrust)
    return out
