"""PROBLEM.json and PLAN.json: the planner's contract with every other tool.

Decoding is strict: an unknown field, a wrong type or a non-finite number is refused with a
:class:`ProblemError` naming the field, because a typo in a flight plan must never fall
back to a default silently.
"""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from onboard.constants import GRAVITY_NED
from onboard.decoding import RepeatedKey, unique_object
from onboard.planning.problem import PlanningProblem, ProblemError, make_problem
from onboard.planning.trajectory import PiecewiseThrustTrajectory

if TYPE_CHECKING:
    from onboard.planning.pipeline import Plan

PROBLEM_FIELDS = (
    "waypoints_ned",
    "u_max",
    "v_max",
    "v_blur",
    "switching_points",
    "start",
    "end_velocity_ned",
    "min_thrust_up",
    "gravity_ned",
    "v_max_up",
    "v_max_down",
    "drag_per_s",
    "tilt_max_deg",
    "v_max_horizontal",
    "v_max_horizontal_legs",
    "v_max_vertical_legs",
)
LEG_BOUND_FIELDS = ("v_max_horizontal_legs", "v_max_vertical_legs")
START_FIELDS = ("position_ned", "velocity_ned")


def _load(data: bytes | str | dict[str, Any], what: str) -> dict[str, Any]:
    if isinstance(data, (bytes, bytearray, str)):
        try:
            data = json.loads(data, object_pairs_hook=unique_object)
        except RepeatedKey as repeated:
            raise ProblemError(repeated.field or "problem", repeated.message) from None
        except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError, a 5000-digit int
            raise ProblemError(what, f"not valid JSON ({exc})") from None
        except RecursionError:  # json's C scanner recurses once per nesting level
            raise ProblemError(what, "not valid JSON (nested too deeply)") from None
    if not isinstance(data, dict):
        raise ProblemError(what, "must be a JSON object")
    return data


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _float(value: int | float, field: str) -> float:
    """JSON integers are unbounded: ``float(10**400)`` raises OverflowError, not a refusal."""
    try:
        number = float(value)
    except OverflowError:
        raise ProblemError(field, "must be finite (no NaN or inf)") from None
    if not math.isfinite(number):
        raise ProblemError(field, "must be finite (no NaN or inf)")
    return number


def _triple(value: object, field: str) -> list[float]:
    if not isinstance(value, list) or len(value) != 3 or not all(_is_number(c) for c in value):
        raise ProblemError(field, "must be a list of 3 numbers")
    return [_float(c, field) for c in value]


def _number(data: dict[str, Any], field: str) -> float:
    value = data[field]
    if not _is_number(value):
        raise ProblemError(field, "must be a number")
    return _float(value, field)


def _require(obj: dict[str, Any], keys: tuple[str, ...]) -> None:
    for key in keys:
        if key not in obj:
            raise ProblemError(key, "is required")


def _leg_bounds(value: object, field: str, n: int) -> list[float]:
    """One bound per leg (entry i: the leg into waypoint i), ``null`` where a leg has none
    of its own (JSON has no inf)."""
    if not isinstance(value, list) or len(value) != n:
        raise ProblemError(field, f"must be a list of {n} numbers or nulls, one per waypoint")
    bounds = []
    for i, entry in enumerate(value):
        if entry is not None and not _is_number(entry):
            raise ProblemError(f"{field}[{i}]", "must be a number or null")
        bounds.append(math.inf if entry is None else _float(entry, f"{field}[{i}]"))
    return bounds


def _leg_bounds_json(bounds: np.ndarray | None) -> list[float | None] | None:
    return None if bounds is None else [None if math.isinf(b) else float(b) for b in bounds]


# The most waypoints a PROBLEM.json may hold. Unbounded, 100 000 scattered 3-D viewpoints
# grew past 8 GB of memory within a minute (a lawnmower of as many planned in 15 s in
# 0.9 GB, but a scattered set has no lanes to cut it at). A cap of the file contract only:
# the daemon's surveys are bounded by survey.max_area_m2 and the battery check instead.
MAX_PROBLEM_WAYPOINTS = 20_000


def problem_from_json(data: bytes | str | dict[str, Any]) -> PlanningProblem:
    """Decode and validate PROBLEM.json."""
    obj = _load(data, "problem")
    for key in obj:
        if key not in PROBLEM_FIELDS:
            raise ProblemError(
                key or "problem", f"unknown field {key!r} (known: {', '.join(PROBLEM_FIELDS)})"
            )
    _require(obj, ("waypoints_ned", "u_max", "v_max"))
    waypoints = obj["waypoints_ned"]
    if not isinstance(waypoints, list):
        raise ProblemError("waypoints_ned", "must be a list of [n, e, d] triples")
    if len(waypoints) > MAX_PROBLEM_WAYPOINTS:
        raise ProblemError(
            "waypoints_ned",
            f"{len(waypoints)} waypoints, more than {MAX_PROBLEM_WAYPOINTS}: split the survey",
        )
    points = [_triple(w, f"waypoints_ned[{i}]") for i, w in enumerate(waypoints)]
    if not points:
        raise ProblemError("waypoints_ned", "needs at least 1 waypoint")
    kwargs: dict[str, Any] = {"u_max": _number(obj, "u_max"), "v_max": _number(obj, "v_max")}
    blur = obj.get("v_blur")
    if isinstance(blur, list):  # one bound per waypoint
        if len(blur) != len(points):
            raise ProblemError("v_blur", f"has {len(blur)} entries for {len(points)} waypoints")
        for i, value in enumerate(blur):
            if not _is_number(value):
                raise ProblemError(f"v_blur[{i}]", "must be a number")
        kwargs["v_blur"] = [_float(value, f"v_blur[{i}]") for i, value in enumerate(blur)]
    elif blur is not None:
        kwargs["v_blur"] = _number(obj, "v_blur")
    # m/s, null or absent: v_max; the airframe's, null or absent: none
    for key in ("v_max_up", "v_max_down", "tilt_max_deg", "v_max_horizontal"):
        if obj.get(key) is not None:
            kwargs[key] = _number(obj, key)
    for key in LEG_BOUND_FIELDS:
        if obj.get(key) is not None:
            kwargs[key] = _leg_bounds(obj[key], key, len(points))
    if obj.get("drag_per_s") is not None:
        kwargs["drag_per_s"] = _number(obj, "drag_per_s")
    if "switching_points" in obj:
        k = obj["switching_points"]
        if isinstance(k, bool) or not isinstance(k, int):
            raise ProblemError("switching_points", "must be an integer")
        kwargs["switching_points"] = k
    if "min_thrust_up" in obj:
        kwargs["min_thrust_up"] = _number(obj, "min_thrust_up")
    if "gravity_ned" in obj:
        kwargs["gravity"] = _triple(obj["gravity_ned"], "gravity_ned")
    if "end_velocity_ned" in obj and obj["end_velocity_ned"] is not None:
        kwargs["end_velocity"] = _triple(obj["end_velocity_ned"], "end_velocity_ned")
    start = obj.get("start")
    if start is not None:
        if not isinstance(start, dict):
            raise ProblemError("start", "must be an object with position_ned, velocity_ned")
        for key in start:
            if key not in START_FIELDS:
                raise ProblemError(f"start.{key}", "unknown field")
        if start.get("position_ned") is not None:
            kwargs["start_position"] = _triple(start["position_ned"], "start.position_ned")
        if start.get("velocity_ned") is not None:
            kwargs["start_velocity"] = _triple(start["velocity_ned"], "start.velocity_ned")
    return make_problem(points, **kwargs)


def problem_to_json(problem: PlanningProblem) -> dict[str, Any]:
    """The PROBLEM.json that decodes back to ``problem`` (after its merges)."""
    return {
        "waypoints_ned": problem.waypoints.tolist(),
        "u_max": problem.u_max,
        "v_max": problem.v_max,
        "v_blur": (
            problem.v_blur.tolist() if isinstance(problem.v_blur, np.ndarray) else problem.v_blur
        ),
        "switching_points": problem.switching_points,
        "start": {"position_ned": problem.r0.tolist(), "velocity_ned": problem.v0.tolist()},
        "end_velocity_ned": problem.v_end.tolist(),
        "min_thrust_up": problem.min_thrust_up,
        "gravity_ned": problem.gravity.tolist(),
        "v_max_up": problem.v_max_up,
        "v_max_down": problem.v_max_down,
        "drag_per_s": problem.drag_per_s,
        "tilt_max_deg": problem.tilt_max_deg,
        "v_max_horizontal": problem.v_max_horizontal,
        "v_max_horizontal_legs": _leg_bounds_json(problem.v_max_horizontal_legs),
        "v_max_vertical_legs": _leg_bounds_json(problem.v_max_vertical_legs),
    }


def plan_to_json(plan: Plan) -> dict[str, Any]:
    """PLAN.json: the contract fields plus reason, notes, waypoints and IPOPT iterations.

    ``drag_per_s`` is the drag the pieces were planned with: the trajectory integrates it,
    and ``problem`` echoes the whole airframe model (drag, tilt, horizontal speed norm).
    """
    traj = plan.trajectory
    return {
        "duration_s": traj.duration,
        "method": plan.method,
        "status": plan.status,
        "reason": plan.reason,
        "notes": list(plan.notes),
        "gravity_ned": traj.gravity.tolist(),
        "drag_per_s": traj.drag_per_s,
        "start": {
            "position_ned": traj.start_position.tolist(),
            "velocity_ned": traj.start_velocity.tolist(),
        },
        "pieces": [
            {"dt": float(h), "thrust_ned": u.tolist()}
            for h, u in zip(traj.dt, traj.thrust, strict=True)
        ],
        "waypoint_piece_index": list(traj.waypoint_piece_index),
        "waypoint_times_s": traj.waypoint_times.tolist(),
        "waypoints_ned": plan.problem.waypoints.tolist(),
        "timings_s": {k: float(v) for k, v in plan.timings_s.items()},
        "ipopt_iterations": plan.ipopt_iterations,
        "verification": plan.verification.to_json(),
        "problem": problem_to_json(plan.problem),
    }


def trajectory_from_plan_json(data: bytes | str | dict[str, Any]) -> PiecewiseThrustTrajectory:
    """The flyable trajectory of a PLAN.json (the inverse of :func:`plan_to_json`)."""
    obj = _load(data, "plan")
    _require(obj, ("start", "pieces", "waypoint_piece_index"))
    start = obj["start"]
    if not isinstance(start, dict):
        raise ProblemError("start", "must be an object")
    position = _triple(start.get("position_ned"), "start.position_ned")
    velocity = _triple(start.get("velocity_ned"), "start.velocity_ned")
    gravity = _triple(obj.get("gravity_ned", list(GRAVITY_NED)), "gravity_ned")
    drag = obj.get("drag_per_s", 0.0)  # absent in plans from before the airframe model
    if not _is_number(drag) or not (math.isfinite(_float(drag, "drag_per_s")) and drag >= 0.0):
        raise ProblemError("drag_per_s", "must be a number >= 0")
    pieces = obj["pieces"]
    if not isinstance(pieces, list):
        raise ProblemError("pieces", "must be a list")
    dt = np.empty(len(pieces))
    thrust = np.empty((len(pieces), 3))
    for i, piece in enumerate(pieces):
        if not isinstance(piece, dict) or "dt" not in piece or not _is_number(piece["dt"]):
            raise ProblemError(f"pieces[{i}].dt", "must be a number")
        dt[i] = float(piece["dt"])
        if not (math.isfinite(dt[i]) and dt[i] >= 0.0):
            raise ProblemError(f"pieces[{i}].dt", "must be finite and >= 0")
        thrust[i] = _triple(piece.get("thrust_ned"), f"pieces[{i}].thrust_ned")
    index = obj["waypoint_piece_index"]
    if not isinstance(index, list) or not all(
        isinstance(i, int) and not isinstance(i, bool) and -1 <= i < len(pieces) for i in index
    ):
        raise ProblemError("waypoint_piece_index", "must be a list of piece indices (>= -1)")
    return PiecewiseThrustTrajectory(
        np.array(position),
        np.array(velocity),
        dt,
        thrust,
        tuple(index),
        np.array(gravity),
        drag_per_s=float(drag),
    )
