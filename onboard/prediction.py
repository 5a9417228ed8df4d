"""What PX4 will fly, predicted before flight, and the plan tightened until no picture blurs.

The planner's trajectory is what the daemon streams; the vehicle trails it through PX4's
position, attitude and rate loops and the airframe's drag, and passes a viewpoint faster
than the plan where the plan dips to ``v_blur`` only briefly (the loops smooth the dip).
A blanket margin on ``v_blur`` costs time at every viewpoint and still misses where it
matters, so instead the plan is flown through the simulator's own PX4 + airframe model
(:func:`onboard.sim.predict.predict_flight`), the speed at each predicted passage (where
the vehicle crosses the viewpoint's plane, as the camera fires) is read off, and only the
viewpoints that would blur get a tighter bound before re-planning.

Pure: numpy in, numpy out; the daemon's planner worker runs it beside the solve.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from onboard.planning.pipeline import Plan, plan
from onboard.planning.problem import MERGE_TOLERANCE_M, FloatArray, PlanningProblem
from onboard.planning.trajectory import SampledTrajectory
from onboard.sim.predict import predict_flight
from onboard.vehicle.trigger_geometry import MIN_CLOSING_SPEED_M_S
from onboard.vehicle.trigger_rules import PASSED_STOP_FACTOR, STOP_SPEED_M_S, TriggerRules

SETPOINT_RATE_HZ = 50.0
HOLD_AFTER_S = 3.0  # the streamer holds the last setpoint; the vehicle settles onto it
#: The camera fires a stop at the vehicle's first closest approach within this of the
#: viewpoint (``camera._decide_stop``: within ``miss_tolerance_m``, or up to
#: ``PASSED_STOP_FACTOR`` of it when moving away; 2 x 0.5 m by default), not after PX4's
#: overshoot has settled: the pass, not the return, is the picture's speed.
STOP_PASS_M = PASSED_STOP_FACTOR * TriggerRules().miss_tolerance_m
#: A tightened bound never goes below this fraction of the camera's v_blur: a predicted
#: passage that far above the bound is a model failure to report, not to chase.
MIN_BOUND_FRACTION = 0.3
#: How much a predicted passage slows per m/s the viewpoint's bound is lowered: well under
#: one, because PX4's loops smooth the plan's dip at the viewpoint over the neighbouring
#: pieces (demo survey in the simulator's model: 0.6 for the first m/s, 0.45 for the next).
#: The first step assumes 0.5; later ones measure it (secant), within this range.
INITIAL_PASSAGE_SLOPE = 0.5
PASSAGE_SLOPE_RANGE = (0.2, 1.0)
RELAX_BAND_M_S = 0.15
#: A leg is part of a lane (pictures at both ends, flown straight on) when its heading is
#: within this of the leg before or after it; every other leg is a transit (the climb to the
#: first viewpoint, a turn between lanes), where no picture is taken between its ends.
LANE_HEADING_DEG = 20.0
#: How much the predicted passage at a lane's first viewpoint slows per m/s the transit
#: into it is capped lower (a first guess, as :data:`INITIAL_PASSAGE_SLOPE`).
TRANSIT_PASSAGE_SLOPE = 0.5
#: The vertical speed a level lane may still use (|v_d|): small against the lane speed, as
#: altitude is GSD, but not 0, which fixes every knot's v_d and leaves IPOPT a singular step
#: at zero-length pieces (measured: Error_In_Step_Computation on the demo survey).
LANE_VERTICAL_M_S = 0.2
#: The share of the time left that a plan may take: its flight prediction comes after it
#: within the same limit (7.3 s after a plan of 4028 viewpoints held to 50 s: the daemon's
#: worker was killed at its 60 s before it could answer).
PLAN_SHARE_OF_TIME_LEFT = 0.85


@dataclass(frozen=True)
class PassagePrediction:
    """The predicted passage of every viewpoint (arrays of length N)."""

    time_s: FloatArray  # trajectory time of the passage
    speed_m_s: FloatArray  # predicted speed there (what blurs the picture)
    along_m: FloatArray  # offset from the viewpoint along the planned velocity
    across_m: FloatArray  # horizontal offset across it (right of the lane > 0)
    distance_m: FloatArray  # 3-D distance to the viewpoint
    by_crossing: np.ndarray  # bool: crossed the plane (else: closest approach)
    tracking_error_rms_m: float
    tracking_error_max_m: float


def setpoint_stream(
    trajectory: SampledTrajectory, rate_hz: float = SETPOINT_RATE_HZ
) -> tuple[FloatArray, ...]:
    """The setpoints the streamer sends: (t, position, velocity, thrust acceleration) at
    ``rate_hz``, then the last one held for :data:`HOLD_AFTER_S`."""
    period = 1.0 / rate_hz
    t = np.arange(0.0, trajectory.duration + HOLD_AFTER_S, period)
    sample = trajectory.sample(np.minimum(t, trajectory.duration))
    velocity = np.array(sample.velocity, dtype=float)
    acceleration = np.array(sample.acceleration, dtype=float)
    after = t > trajectory.duration
    end = trajectory.sample(trajectory.duration)
    velocity[after] = np.asarray(end.velocity, dtype=float)
    acceleration[after] = np.asarray(end.acceleration, dtype=float)
    return t, np.asarray(sample.position, dtype=float), velocity, acceleration


def _lane_axes(direction: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Unit along (the planned velocity) and horizontal across (to its right)."""
    along = direction / np.linalg.norm(direction)
    horizontal = math.hypot(float(along[0]), float(along[1]))
    across = (
        np.array([-along[1], along[0], 0.0]) / horizontal
        if horizontal > 1e-6
        else np.array([0.0, 1.0, 0.0])
    )
    return along, across


def _passage_index(offsets: FloatArray, closing: FloatArray, lo: int, hi: int) -> float | None:
    """Fractional index of the first crossing of the plane (offset - -> +) in [lo, hi)."""
    segment = offsets[lo:hi]
    ahead = np.flatnonzero(
        (segment[:-1] < 0.0) & (segment[1:] >= 0.0) & (closing[lo + 1 : hi] > MIN_CLOSING_SPEED_M_S)
    )
    if ahead.size == 0:
        return None
    k = lo + int(ahead[0])
    span = offsets[k + 1] - offsets[k]
    return k + (float(-offsets[k] / span) if span > 0.0 else 0.0)


def _stop_index(distance: FloatArray, lo: int, hi: int) -> int:
    """Where the camera fires a stop in ``[lo, hi)``: the first closest approach within
    :data:`STOP_PASS_M` (the distance turns from falling to rising), else the nearest point.

    A vehicle that overshoots the stop and comes back is nearest on the way back, slow;
    the picture was taken on the way through, at the pass's speed.
    """
    d = distance[lo:hi]
    turning = np.flatnonzero((d[1:] > d[:-1]) & (d[:-1] <= STOP_PASS_M))
    return lo + int(turning[0] if turning.size else np.argmin(d))


def _interp_row(array: FloatArray, index: float) -> FloatArray:
    k = min(math.floor(index), len(array) - 2)
    frac = index - k
    return np.asarray(array[k] * (1.0 - frac) + array[k + 1] * frac, dtype=np.float64)


def predict_passages(
    trajectory: SampledTrajectory,
    viewpoints: FloatArray,
    params: Mapping[str, float] | None = None,
    window_s: float = 3.0,
) -> PassagePrediction:
    """Fly ``trajectory`` through PX4's model and find where each viewpoint is passed.

    A viewpoint is passed where the predicted path crosses the plane through it normal to
    the planned velocity there (how the camera fires), searched in order within
    ``window_s`` of its planned time; a stop, or a plane never crossed, takes the first
    closest approach in that window (:func:`_stop_index`).
    """
    t, position, velocity, acceleration = setpoint_stream(trajectory)
    flown = predict_flight(
        t, position, velocity, acceleration, params=params, start_position=position[0]
    )
    error = flown.error(position)
    planned_times = np.asarray(trajectory.waypoint_times, dtype=float)
    planned = trajectory.sample(planned_times)
    n = len(viewpoints)
    out = {key: np.zeros(n) for key in ("time", "speed", "along", "across", "distance")}
    by_crossing = np.zeros(n, dtype=bool)
    period = float(t[1] - t[0])
    earliest = 0
    for i in range(n):
        w = np.asarray(viewpoints[i], dtype=float)
        lo = max(earliest, int((planned_times[i] - window_s) / period))
        hi = min(len(t), int((planned_times[i] + window_s) / period) + 2)
        direction = np.asarray(planned.velocity[i], dtype=float)
        index: float | None = None
        if float(np.linalg.norm(direction)) >= STOP_SPEED_M_S and hi - lo >= 2:
            along, across = _lane_axes(direction)
            offsets = (flown.position - w) @ along
            index = _passage_index(offsets, flown.velocity @ along, lo, hi)
        else:
            along, across = _lane_axes(
                direction if np.linalg.norm(direction) > 1e-9 else np.array([1.0, 0.0, 0.0])
            )
        by_crossing[i] = index is not None
        if index is None:  # a stop, or never crossed: the closest approach, as the camera
            index = float(_stop_index(np.linalg.norm(flown.position - w, axis=1), lo, hi))
        p = _interp_row(flown.position, index)
        out["time"][i] = index * period
        out["speed"][i] = float(np.linalg.norm(_interp_row(flown.velocity, index)))
        out["along"][i] = float((p - w) @ along)
        out["across"][i] = float((p - w) @ across)
        out["distance"][i] = float(np.linalg.norm(p - w))
        earliest = math.floor(index)
    return PassagePrediction(
        time_s=out["time"],
        speed_m_s=out["speed"],
        along_m=out["along"],
        across_m=out["across"],
        distance_m=out["distance"],
        by_crossing=by_crossing,
        tracking_error_rms_m=float(np.sqrt(np.mean(error**2))),
        tracking_error_max_m=float(np.max(error)),
    )


@dataclass(frozen=True)
class FlyablePlan:
    plan: Plan
    prediction: PassagePrediction
    v_blur_bounds: FloatArray | None  # the per-viewpoint bounds the plan was made with
    replans: int
    blur_ok: bool  # every predicted passage within the camera's v_blur
    horizontal_cap: float | None = None  # the lanes' speed cap (or the last resort's)
    leg_bounds: FloatArray | None = None  # the per-leg horizontal bounds it was made with

    def to_json(self, v_blur: float | None, target_fraction: float) -> dict[str, Any]:
        pred = self.prediction
        return {
            "model": "PX4 v1.16 position/attitude/rate control + airframe drag (onboard.sim)",
            "replans": self.replans,
            "blur_ok": self.blur_ok,
            "horizontal_speed_cap_m_s": self.horizontal_cap,
            "v_blur": v_blur,
            "target_speed_m_s": None if v_blur is None else v_blur * target_fraction,
            "tracking_error_rms_m": pred.tracking_error_rms_m,
            "tracking_error_max_m": pred.tracking_error_max_m,
            "viewpoints": [
                {
                    "speed_m_s": float(pred.speed_m_s[i]),
                    "along_m": float(pred.along_m[i]),
                    "across_m": float(pred.across_m[i]),
                    "distance_m": float(pred.distance_m[i]),
                    "time_s": float(pred.time_s[i]),
                    "fired_by": "crossing" if pred.by_crossing[i] else "closest_approach",
                    "v_blur_bound": (
                        None if self.v_blur_bounds is None else float(self.v_blur_bounds[i])
                    ),
                    "leg_speed_bound_m_s": _finite_or_none(self.leg_bounds, i),
                }
                for i in range(len(pred.speed_m_s))
            ],
        }


def plan_flyable(
    problem: PlanningProblem,
    *,
    params: Mapping[str, float] | None = None,
    target_fraction: float = 0.95,
    max_replans: int = 3,
    time_limit_s: float | None = None,
    speed_cap: bool = True,
) -> FlyablePlan:
    """Plan, predict the flight, and re-plan the viewpoints whose passage would blur.

    ``problem.v_blur`` is the camera's blur speed (scalar or per viewpoint); a viewpoint
    whose predicted passage is faster than ``target_fraction`` of it gets its bound lowered
    by the excess over the measured slope (:data:`INITIAL_PASSAGE_SLOPE`), at most
    ``max_replans`` times. The last plan is returned whether or
    not every passage is within the target (``blur_ok`` says which), so the caller decides.
    Where lowering single bounds cannot do it (viewpoints far apart), one more plan caps
    the horizontal speed everywhere at the target.

    ``speed_cap`` (the default) starts from that cap: lanes flown at a constant speed just
    under ``v_blur`` are what PX4 tracks best (flown on PX4 v1.16 SITL, demo survey: the
    uncapped plan's dips at the viewpoints put the pictures anywhere between 1.8 and 6.6
    m/s, as PX4 followed some dips and lagged others), and the per-viewpoint loop then
    only handles what the cap does not.
    """
    camera = problem.waypoint_v_blur
    target = None if camera is None else camera * target_fraction
    attempt = _Attempts(problem.waypoints, params, target, time.perf_counter(), time_limit_s)
    cap: float | None = None
    if speed_cap and camera is not None:
        cap = float(np.min(camera) * target_fraction)
        problem = _lane_capped(problem, cap)
    best = attempt(problem, None if camera is None else np.array(camera, dtype=float), 0, cap)
    if camera is None or target is None:
        return best
    best, replans = _tighten(attempt, problem, best, target, camera, cap, max_replans)
    if cap is None and not np.all(best.prediction.speed_m_s <= camera):
        # Sparse viewpoints: the plan sprints between them and PX4 passes each one at
        # the sprint's pace however deep the dip at the viewpoint. Cap the horizontal
        # speed everywhere at the target instead: slower transits, no blurred picture.
        cap = float(np.min(target))
        replans += 1
        capped = attempt(_capped(problem, cap), camera.copy(), replans, cap)
        best = capped if _better(capped, best) else best
    return replace(best, replans=replans, blur_ok=bool(np.all(best.prediction.speed_m_s <= camera)))


@dataclass(frozen=True)
class _Attempts:
    """One attempt of the loop: plan a variant within what is left of the time limit,
    predict its flight, and judge the passages against the target."""

    waypoints: FloatArray
    params: Mapping[str, float] | None
    target: FloatArray | None
    started: float
    time_limit_s: float | None

    def _left_s(self) -> float | None:
        """What is left of the time limit (s; negative once past it), or None without one."""
        if self.time_limit_s is None:
            return None
        return self.time_limit_s - (time.perf_counter() - self.started)

    def out_of_time(self) -> bool:
        """The limit has passed: whoever set it (the daemon kills its planner worker there)
        needs the answer now, not after more re-plans at 0.1 s each."""
        left = self._left_s()
        return left is not None and left <= 0.0

    def __call__(
        self, variant: PlanningProblem, bounds: FloatArray | None, replans: int, cap: float | None
    ) -> FlyablePlan:
        left = self._left_s()
        limit = None if left is None else max(PLAN_SHARE_OF_TIME_LEFT * left, 0.1)
        result = plan(variant, time_limit_s=limit)
        prediction = predict_passages(result.trajectory, self.waypoints, self.params)
        within = self.target is None or bool(np.all(prediction.speed_m_s <= self.target))
        return FlyablePlan(
            result,
            prediction,
            bounds,
            replans,
            within,
            horizontal_cap=cap,
            leg_bounds=variant.v_max_horizontal_legs,
        )


def _tighten(
    attempt: _Attempts,
    problem: PlanningProblem,
    best: FlyablePlan,
    target: FloatArray,
    camera: FloatArray,
    cap: float | None,
    max_replans: int,
) -> tuple[FlyablePlan, int]:
    """Lower the bounds of the viewpoints (or of the transits into them) whose predicted
    passage would blur, and re-plan; the best attempt and how many re-plans it took."""
    current, replans = best, 0
    previous: tuple[FloatArray, FloatArray] | None = None
    transits = ~lane_legs(problem)
    # past the limit, only a plan outside the target is worth another (fallback) attempt
    while replans < max_replans and not (attempt.out_of_time() and best.blur_ok):
        step = _next_bounds(current, previous, target, camera, transits, cap)
        if step is None:
            break
        bounds, legs = step
        assert current.v_blur_bounds is not None  # a camera: every attempt has bounds
        previous = (current.v_blur_bounds, current.prediction.speed_m_s)
        replans += 1
        variant = replace(problem, v_blur=bounds.copy(), v_max_horizontal_legs=legs)
        current = attempt(variant, bounds, replans, cap)
        best = current if _better(current, best) else best
    return best, replans


def _finite_or_none(values: FloatArray | None, i: int) -> float | None:
    return None if values is None or not math.isfinite(values[i]) else float(values[i])


def _next_bounds(
    current: FlyablePlan,
    previous: tuple[FloatArray, FloatArray] | None,
    target: FloatArray,
    camera: FloatArray,
    transits: np.ndarray,
    cap: float | None,
) -> tuple[FloatArray, FloatArray | None] | None:
    """The next (viewpoint bounds, leg bounds), or None when every passage is as it should be.

    A lane's first viewpoint passed too fast after a transit is PX4 carrying the transit's
    speed into the lane: lowering the viewpoint's own bound only deepens a dip PX4 smooths
    over, so the transit is capped lower instead, down to the lanes' cap; past that, the
    viewpoint's bound as everywhere else.
    """
    assert current.v_blur_bounds is not None
    speed = current.prediction.speed_m_s
    legs = current.leg_bounds
    lowered_legs: FloatArray | None = None
    skip = np.zeros(len(speed), dtype=bool)
    if legs is not None and cap is not None:
        flown = _leg_speeds(current.plan.trajectory, len(speed))
        skip = transits & (speed > target) & (np.minimum(legs, flown) > cap + 1e-6)
        if skip.any():
            lowered_legs = legs.copy()
            step = (speed[skip] - target[skip]) / TRANSIT_PASSAGE_SLOPE
            lowered_legs[skip] = np.maximum(np.minimum(legs[skip], flown[skip]) - step, cap)
    bounds = _lowered_bounds(current.v_blur_bounds, speed, previous, target, camera, skip)
    if bounds is None and lowered_legs is None:
        return None
    return (
        current.v_blur_bounds.copy() if bounds is None else bounds,
        legs if lowered_legs is None else lowered_legs,
    )


def _leg_speeds(trajectory: SampledTrajectory, n: int, period: float = 0.02) -> FloatArray:
    """The planned largest horizontal speed on the leg into each of the ``n`` viewpoints."""
    t = np.arange(0.0, trajectory.duration, period)
    velocity = np.asarray(trajectory.sample(t).velocity, dtype=float)
    leg = np.minimum(np.searchsorted(np.asarray(trajectory.waypoint_times), t, "left"), n - 1)
    fastest = np.zeros(n)
    np.maximum.at(fastest, leg, np.hypot(velocity[:, 0], velocity[:, 1]))
    return fastest


def _lowered_bounds(
    bounds: FloatArray,
    speed: FloatArray,
    previous: tuple[FloatArray, FloatArray] | None,
    target: FloatArray,
    camera: FloatArray,
    skip: np.ndarray | None = None,
) -> FloatArray | None:
    """The next per-viewpoint bounds, or None when every passage is where it should be.

    A passage above the target lowers its bound by the excess over the slope (measured by
    secant from the previous step, else :data:`INITIAL_PASSAGE_SLOPE`); one lowered too far
    (well under the target) gives half of its shortfall back.
    """
    over = speed > target
    if skip is not None:  # handled by their transit's bound
        over &= ~skip
    under = (speed < target - RELAX_BAND_M_S) & (bounds < camera)
    if not over.any() and not under.any():
        return None
    slope = np.full(len(bounds), INITIAL_PASSAGE_SLOPE)
    if previous is not None:
        moved = previous[0] - bounds
        with np.errstate(divide="ignore", invalid="ignore"):
            measured = (previous[1] - speed) / moved
        slope = np.where(np.abs(moved) > 1e-6, np.clip(measured, *PASSAGE_SLOPE_RANGE), slope)
    step = (target - speed) / slope
    lowered = bounds.copy()
    lowered[over] += step[over]
    lowered[under] += 0.5 * step[under]
    return np.asarray(np.clip(lowered, camera * MIN_BOUND_FRACTION, camera), dtype=np.float64)


def lane_legs(problem: PlanningProblem) -> np.ndarray:
    """(N,) bool: is the leg into viewpoint ``i`` part of a lane (see :data:`LANE_HEADING_DEG`)?

    Entry 0, the leg from the start position, is never one, except in a survey of one
    viewpoint (an area under one picture): it ends there at rest, PX4 overshoots the
    plan's stop and the camera fires as the vehicle passes (measured on the simulator:
    4.28 m/s against a v_blur of 1.90), at the approach's speed, so it is flown as a lane.
    """
    if problem.n_waypoints == 1:
        return np.array([True])
    legs = np.diff(problem.waypoints, axis=0)
    length = np.linalg.norm(legs, axis=1)
    unit = legs / np.maximum(length, 1e-9)[:, None]
    straight = np.sum(unit[1:] * unit[:-1], axis=1) >= math.cos(math.radians(LANE_HEADING_DEG))
    lane = np.zeros(len(legs), dtype=bool)
    lane[1:] |= straight  # continues the leg before it
    lane[:-1] |= straight  # continued by the leg after it
    return np.concatenate([[False], lane])


def _horizontal_reach(problem: PlanningProblem) -> float:
    """The fastest horizontal speed the problem allows anyway: its norm bound, else the
    diagonal of its per-axis box."""
    if problem.v_max_horizontal is not None:
        return problem.v_max_horizontal
    return math.hypot(problem.v_max, problem.v_max)


def _lane_capped(problem: PlanningProblem, cap: float) -> PlanningProblem:
    """The lanes capped at ``cap``, the transits between them left to the airframe's limits.

    A cap above what the airframe may fly binds nothing and is put at its reach: a shutter
    of 1/100 000 s makes ``v_blur`` 2000 m/s, and a leg bound of 1680 m/s in PLAN.json's
    ``problem`` made the echo one that ``onboard plan`` refuses (at most 1000 m/s).
    """
    lanes = lane_legs(problem)
    legs = np.where(lanes, min(cap, _horizontal_reach(problem)), np.inf)
    if problem.v_max_horizontal_legs is not None:
        legs = np.minimum(legs, problem.v_max_horizontal_legs)
    # a level lane is flown level: no climb shed between its pictures (the minimum-time plan
    # otherwise trades the last of the climb to the first viewpoint for a dip in the lane)
    start = problem.r0 if problem.start_position is not None else problem.waypoints[0]
    path = np.vstack([start, problem.waypoints])
    level = lanes & (np.abs(np.diff(path[:, 2])) <= MERGE_TOLERANCE_M)
    vertical = np.where(level, LANE_VERTICAL_M_S, np.inf)
    if problem.v_max_vertical_legs is not None:
        vertical = np.minimum(vertical, problem.v_max_vertical_legs)
    return replace(problem, v_max_horizontal_legs=legs, v_max_vertical_legs=vertical)


def _capped(problem: PlanningProblem, cap: float) -> PlanningProblem:
    return replace(problem, v_max_horizontal=min(cap, _horizontal_reach(problem)))


def _better(candidate: FlyablePlan, best: FlyablePlan) -> bool:
    """Within the target beats outside it; then the shorter plan; outside, the slower
    worst passage."""
    if candidate.blur_ok != best.blur_ok:
        return candidate.blur_ok
    if candidate.blur_ok:
        return candidate.plan.duration_s < best.plan.duration_s
    return float(np.max(candidate.prediction.speed_m_s)) < float(np.max(best.prediction.speed_m_s))
