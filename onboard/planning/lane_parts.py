"""The short problems a lane plan is made of (:mod:`onboard.planning.lanes` finds the cuts),
and how their answers are stitched into the whole plan.

Each is a :class:`~onboard.planning.problem.PlanningProblem` of its own: a lane's chunk and
its periodic leg, and the stretches between the cut viewpoints, held at the cuts' periodic
velocity. Nothing here solves anything (:mod:`onboard.planning.lane_plan` hands them to the
pipeline).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from onboard.planning.dynamics import ThrustBall
from onboard.planning.lanes import LANE_MARGIN_LEGS, Lane
from onboard.planning.problem import FloatArray, PlanningProblem
from onboard.planning.shooting import reshoot
from onboard.planning.trajectory import PiecewiseThrustTrajectory

# The periodic leg is the middle of a run of 2 x this many legs from rest to rest: three legs
# in, its passages agreed along the lane to 5e-5 m/s (LANE_PERIODIC_TOL_M_S).
LANE_CHUNK_HALF = 3
# The chunk's middle viewpoints must agree on their speed along the lane to this, and its two
# middle legs on their duration to LANE_PERIODIC_RTOL, or the lane is not taken to be
# periodic. Measured: at most 5e-5 m/s and 6e-7 on the bench's 800-viewpoint surveys and a
# 20 m lawnmower, where the whole passage velocity differed by up to 0.012 m/s.
LANE_PERIODIC_TOL_M_S = 0.01
LANE_PERIODIC_RTOL = 1e-3


@dataclass(frozen=True)
class Flight:
    """A stretch of the stitched plan: its pieces, the pieces on which it reaches its
    waypoints (relative, ``-1``: at the start) and the velocity at each of those."""

    dt: FloatArray
    thrust: FloatArray
    waypoint_piece_index: tuple[int, ...]
    waypoint_velocities: FloatArray  # one row per entry >= 0 of waypoint_piece_index


@dataclass(frozen=True)
class PeriodicLeg:
    """The passage velocity at every cut viewpoint of a lane and one interior leg."""

    velocity: FloatArray
    dt: FloatArray
    thrust: FloatArray

    def flight(self) -> Flight:
        return Flight(self.dt, self.thrust, (len(self.dt) - 1,), self.velocity[None, :])


@dataclass(frozen=True)
class Segment:
    """The waypoints ``first..last`` (indices into the whole problem) after a cut (or the
    start) up to the next cut (or the end); ``repeat`` names the lane when it is one
    interior leg of it."""

    first: int
    last: int
    repeat: Lane | None = None


def cruise_leg(problem: PlanningProblem, lane: Lane) -> PeriodicLeg:
    """A leg at the lane's speed cap throughout: the thrust that holds it against drag."""
    velocity = lane.speed * lane.unit
    pieces = problem.switching_points + 1
    dt = np.full(pieces, lane.leg_length_m / lane.speed / pieces)
    thrust = np.tile(problem.drag_per_s * velocity - problem.gravity, (pieces, 1))
    return PeriodicLeg(velocity, dt, thrust)


def _lane_run(
    problem: PlanningProblem,
    lane: Lane,
    at: FloatArray,
    n_legs: int,
    velocity: FloatArray,
) -> PlanningProblem:
    """``n_legs`` legs of the lane from ``at``, in and out at ``velocity``."""
    start = np.asarray(at, dtype=float)
    n = n_legs + 1  # waypoints, the start among them

    def own(bound: float, legs: FloatArray | None) -> FloatArray | None:
        return None if legs is None else np.full(n, bound)

    return replace(
        problem,
        waypoints=start + np.outer(np.arange(n), lane.leg_length_m * lane.unit),
        v_blur=lane.v_blur,
        start_position=start,
        start_velocity=np.asarray(velocity, dtype=float),
        end_velocity=np.asarray(velocity, dtype=float),
        notes=(),
        v_max_horizontal_legs=own(lane.horizontal_leg_bound, problem.v_max_horizontal_legs),
        v_max_vertical_legs=own(lane.vertical_leg_bound, problem.v_max_vertical_legs),
    )


def chunk_problem(problem: PlanningProblem, lane: Lane, at: FloatArray) -> PlanningProblem:
    """A run of ``2 LANE_CHUNK_HALF`` legs of the lane from ``at``, from rest to rest; its
    middle viewpoint's passage is the periodic one (:func:`chunk_velocity`), and its middle
    leg the warm start of :func:`periodic_problem`."""
    return _lane_run(problem, lane, at, 2 * LANE_CHUNK_HALF, np.zeros(3))


def periodic_problem(
    problem: PlanningProblem, lane: Lane, at: FloatArray, velocity: FloatArray
) -> PlanningProblem:
    """One leg of the lane from ``at``, in and out at ``velocity``: solved from the middle of
    a :func:`chunk_problem`, it is the periodic leg exactly. Read off the chunk as it is,
    its end velocity was ~1e-4 m/s off its start, and the re-shoot that absorbs that on every
    interior leg pushed cruise pieces 2.7e-5 over ``v_max``."""
    return _lane_run(problem, lane, at, 1, velocity)


def chunk_velocity(chunk: PiecewiseThrustTrajectory, lane: Lane) -> FloatArray | None:
    """The passage velocity at the middle viewpoint of a solved :func:`chunk_problem`, or
    None where the lane's optimum does not look periodic there: the speeds along the lane at
    its middle three viewpoints, or the two legs' durations between them, disagree.

    Only those are compared: across the lane and vertically the optimum can be flat (no
    vertical bound, 1 km^2 at 80 m: 0.012 m/s of climb rate that changed no time).
    """
    index = chunk.waypoint_piece_index
    middle = LANE_CHUNK_HALF
    knots = np.array([index[i] + 1 for i in (middle - 1, middle, middle + 1)])
    along = chunk.knot_velocities[knots] @ lane.unit
    durations = np.diff(chunk.knot_times[knots])
    if float(np.ptp(along)) > LANE_PERIODIC_TOL_M_S:
        return None
    if abs(float(durations[1] - durations[0])) > LANE_PERIODIC_RTOL * float(np.max(durations)):
        return None
    return np.array(chunk.knot_velocities[knots[1]], dtype=float)


def segments(
    problem: PlanningProblem, cuts: Sequence[int], lanes: dict[int, Lane]
) -> list[Segment]:
    """The whole survey as stretches between consecutive cut viewpoints, in order."""
    out: list[Segment] = []
    first, previous = 0, -1
    for cut in sorted(cuts):
        one_leg = previous >= 0 and previous == cut - 1
        out.append(
            Segment(first, cut, lanes[cut] if one_leg and lanes[previous] == lanes[cut] else None)
        )
        first, previous = cut + 1, cut
    out.append(Segment(first, problem.n_waypoints - 1))
    return out


def _stretch(
    problem: PlanningProblem,
    lo: int,
    hi: int,
    start: tuple[FloatArray, FloatArray],
    end_velocity: FloatArray,
) -> PlanningProblem:
    """Waypoints ``lo..hi`` of the problem, from ``start`` (position, velocity) to
    ``end_velocity``, with their own bounds."""
    keep = slice(lo, hi + 1)

    def part(values: FloatArray | None) -> FloatArray | None:
        return None if values is None else np.asarray(values, dtype=float)[keep]

    return replace(
        problem,
        waypoints=problem.waypoints[keep],
        v_blur=part(problem.waypoint_v_blur),
        start_position=np.asarray(start[0], dtype=float),
        start_velocity=np.asarray(start[1], dtype=float),
        end_velocity=np.asarray(end_velocity, dtype=float),
        notes=(),
        v_max_horizontal_legs=part(problem.v_max_horizontal_legs),
        v_max_vertical_legs=part(problem.v_max_vertical_legs),
    )


def extended_problem(problem: PlanningProblem, segment: Segment) -> tuple[PlanningProblem, int]:
    """The segment with :data:`LANE_MARGIN_LEGS` more lane legs on each side that ends at a
    cut, from rest and to rest there (the problem's own start and end states elsewhere), and
    the index of the segment's first waypoint in it.

    Rest to rest is the start the pipeline's warm start handles best; held at a cut's
    passage velocity, a short turn between lanes got an SOCP 4.3 times too slow and an NLP
    answer in its basin (the paper's flight: 71 % slower than the whole NLP). The extra legs
    fly the lane as it is flown between cuts, so the answer passes the cut viewpoints close
    to their periodic velocity, and its part between them (:func:`warm_slice`) starts the
    exact segment's NLP in the basin the whole NLP finds.
    """
    last_waypoint = problem.n_waypoints - 1
    after_cut, to_cut = segment.first > 0, segment.last < last_waypoint
    lo = segment.first - 1 - LANE_MARGIN_LEGS if after_cut else 0
    hi = segment.last + LANE_MARGIN_LEGS if to_cut else last_waypoint
    rest = np.zeros(3)
    start = (problem.waypoints[lo], rest) if after_cut else (problem.r0, problem.v0)
    return _stretch(problem, lo, hi, start, rest if to_cut else problem.v_end), segment.first - lo


def segment_key(problem: PlanningProblem) -> bytes:
    """Equal for two segment problems that are one problem moved in space (the dynamics do
    not depend on position), so that one solve serves both."""
    parts: list[object] = [problem.waypoints - problem.r0, problem.v0, problem.v_end]
    parts += [problem.waypoint_v_blur, problem.v_max_horizontal_legs, problem.v_max_vertical_legs]
    chunks = [
        b"-" if x is None else np.round(np.asarray(x, dtype=float), 9).tobytes() + b"|"
        for x in parts
    ]
    return b"".join(chunks)


def segment_problem(
    problem: PlanningProblem, segment: Segment, velocities: dict[int, FloatArray]
) -> PlanningProblem:
    """The segment exactly: from its cut viewpoint (its first waypoint, so that it flies at
    least one leg) or the start, to its end cut or the end, at the cuts' periodic velocity."""
    after_cut = segment.first > 0
    lo = segment.first - 1 if after_cut else 0
    start = (problem.waypoints[lo], velocities[lo]) if after_cut else (problem.r0, problem.v0)
    end_velocity = velocities.get(segment.last, problem.v_end)
    return _stretch(problem, lo, segment.last, start, end_velocity)


@dataclass(frozen=True)
class WarmSlice:
    """The part of an extended answer that flies a segment: its warm start."""

    pieces_per_leg: int
    dt: FloatArray
    thrust: FloatArray
    knot_velocities: FloatArray


def warm_slice(extended: PiecewiseThrustTrajectory, first: int, count: int) -> WarmSlice | None:
    """Waypoints ``first .. first + count - 1`` of a solved :func:`extended_problem` and the
    leg before them (from the cut, or the start), or None unless its legs are of one size."""
    index = np.asarray(extended.waypoint_piece_index)
    start = int(index[first - 1]) + 1 if first > 0 else 0
    stop = int(index[first + count - 1]) + 1
    ends = index[first : first + count]
    legs = np.diff(np.concatenate(([start - 1], ends[ends >= 0])))
    if legs.size == 0 or np.any(legs != legs[0]):
        return None
    return WarmSlice(
        int(legs[0]),
        extended.dt[start:stop].copy(),
        extended.thrust[start:stop].copy(),
        extended.knot_velocities[start : stop + 1].copy(),
    )


def segment_flight(trajectory: PiecewiseThrustTrajectory, after_cut: bool) -> Flight:
    """A solved :func:`segment_problem` as a stretch of the whole plan (its start cut
    viewpoint, reached by the stretch before, left out)."""
    index = trajectory.waypoint_piece_index[1:] if after_cut else trajectory.waypoint_piece_index
    reached = [i for i in index if i >= 0]
    return Flight(
        trajectory.dt,
        trajectory.thrust,
        tuple(index),
        trajectory.knot_velocities[np.array(reached, dtype=int) + 1].reshape(-1, 3),
    )


def stitch(problem: PlanningProblem, flights: Sequence[Flight]) -> PiecewiseThrustTrajectory:
    """The stretches end to end, re-shot against the whole problem so that each leg lands on
    its waypoint from the state the one before really reached."""
    offsets = np.cumsum([0] + [len(f.dt) for f in flights])[:-1]
    index = tuple(
        i + int(offset) if i >= 0 else -1
        for f, offset in zip(flights, offsets, strict=True)
        for i in f.waypoint_piece_index
    )
    dt = np.concatenate([f.dt for f in flights])
    thrust = np.concatenate([f.thrust for f in flights])
    velocities = np.concatenate([f.waypoint_velocities for f in flights])
    corrected = reshoot(problem, dt, thrust, index, velocities, ThrustBall.of(problem))
    return PiecewiseThrustTrajectory(
        problem.r0,
        problem.v0,
        dt,
        corrected,
        index,
        problem.gravity,
        drag_per_s=problem.drag_per_s,
    )
