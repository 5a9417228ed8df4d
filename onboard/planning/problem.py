"""The planning problem of the seed paper, validated once at the door.

Everything downstream (SOCP, NLP, baselines, verifier) may then assume finite numbers, at
least two distinct consecutive waypoints and a vehicle that can hover.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

GRAVITY_NED = (0.0, 0.0, 9.81)
MERGE_TOLERANCE_M = 1e-3  # consecutive waypoints closer than this are one viewpoint

FloatArray = NDArray[np.float64]


class ProblemError(ValueError):
    """The problem cannot be planned; ``field`` names the offending input."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


@dataclass(frozen=True)
class PlanningProblem:
    """Ordered waypoints (N x 3, local NED, m) and the limits to fly through them.

    ``u_max`` is specific thrust (N/kg); ``v_max`` bounds every velocity axis at all times;
    ``v_blur`` bounds the speed at every waypoint (``None``: no bound). ``min_thrust_up``
    optionally keeps ``-u_z >= min_thrust_up`` so the rotors never idle.
    """

    waypoints: FloatArray
    u_max: float
    v_max: float
    v_blur: float | None = None
    switching_points: int = 3
    start_position: FloatArray | None = None
    start_velocity: FloatArray | None = None
    end_velocity: FloatArray | None = None
    min_thrust_up: float = 0.0
    gravity: FloatArray = field(default_factory=lambda: np.array(GRAVITY_NED))
    notes: tuple[str, ...] = ()

    @property
    def n_waypoints(self) -> int:
        return int(self.waypoints.shape[0])

    @property
    def r0(self) -> FloatArray:
        assert self.start_position is not None
        return self.start_position

    @property
    def v0(self) -> FloatArray:
        assert self.start_velocity is not None
        return self.start_velocity

    @property
    def v_end(self) -> FloatArray:
        assert self.end_velocity is not None
        return self.end_velocity

    @property
    def starts_on_first_waypoint(self) -> bool:
        return bool(np.linalg.norm(self.r0 - self.waypoints[0]) < MERGE_TOLERANCE_M)


def _vector(value: object, field_name: str, length: int = 3) -> FloatArray:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ProblemError(field_name, f"must be {length} numbers") from None
    if array.shape != (length,):
        raise ProblemError(field_name, f"must be {length} numbers, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ProblemError(field_name, "must be finite (no NaN or inf)")
    return array


def _scalar(value: object, field_name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ProblemError(field_name, "must be a number")
    number = float(value)
    if not math.isfinite(number):
        raise ProblemError(field_name, "must be finite (no NaN or inf)")
    return number


def make_problem(
    waypoints: object,
    *,
    u_max: float,
    v_max: float,
    v_blur: float | None = None,
    switching_points: int = 3,
    start_position: object | None = None,
    start_velocity: object | None = None,
    end_velocity: object | None = None,
    min_thrust_up: float = 0.0,
    gravity: object = GRAVITY_NED,
) -> PlanningProblem:
    """Validate raw inputs into a :class:`PlanningProblem`.

    Consecutive duplicate waypoints are merged (a zero-length leg has no minimum-time
    solution with a speed bound of zero duration) and the merge is reported in ``notes``.
    """
    try:
        points = np.asarray(waypoints, dtype=float)
    except (TypeError, ValueError):
        raise ProblemError("waypoints_ned", "must be a list of [n, e, d] triples") from None
    if points.ndim != 2 or points.shape[1] != 3:
        raise ProblemError("waypoints_ned", f"must be N x 3, got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ProblemError("waypoints_ned", "must be finite (no NaN or inf)")
    gravity_v = _vector(gravity, "gravity_ned")
    g = float(np.linalg.norm(gravity_v))
    u_max_f = _scalar(u_max, "u_max")
    if u_max_f <= g:
        raise ProblemError("u_max", f"must be > {g:.2f} (the vehicle could not hover)")
    v_max_f = _scalar(v_max, "v_max")
    if v_max_f <= 0.0:
        raise ProblemError("v_max", "must be > 0")
    v_blur_f: float | None = None
    if v_blur is not None:
        v_blur_f = _scalar(v_blur, "v_blur")
        if v_blur_f <= 0.0:
            raise ProblemError("v_blur", "must be > 0 (or null for no bound)")
    if isinstance(switching_points, bool) or not isinstance(switching_points, (int, np.integer)):
        raise ProblemError("switching_points", "must be an integer")
    if not 1 <= int(switching_points) <= 32:
        raise ProblemError("switching_points", "must be in [1, 32]")
    min_up = _scalar(min_thrust_up, "min_thrust_up")
    if not 0.0 <= min_up < g:
        raise ProblemError("min_thrust_up", f"must be in [0, {g:.2f})")

    notes: list[str] = []
    keep = [0]
    for i in range(1, points.shape[0]):
        if np.linalg.norm(points[i] - points[keep[-1]]) < MERGE_TOLERANCE_M:
            notes.append(f"waypoint {i} duplicates waypoint {keep[-1]}: merged")
        else:
            keep.append(i)
    points = points[keep]
    if points.shape[0] < 2:
        raise ProblemError("waypoints_ned", "needs at least 2 distinct waypoints")

    r0 = points[0].copy() if start_position is None else _vector(start_position, "start.position_ned")
    v0 = np.zeros(3) if start_velocity is None else _vector(start_velocity, "start.velocity_ned")
    v_end = np.zeros(3) if end_velocity is None else _vector(end_velocity, "end_velocity_ned")
    if np.max(np.abs(v0)) > v_max_f + 1e-9:
        raise ProblemError("start.velocity_ned", f"an axis exceeds v_max = {v_max_f} m/s")
    if np.max(np.abs(v_end)) > v_max_f + 1e-9:
        raise ProblemError("end_velocity_ned", f"an axis exceeds v_max = {v_max_f} m/s")
    if v_blur_f is not None and np.linalg.norm(v_end) > v_blur_f + 1e-9:
        raise ProblemError("end_velocity_ned", f"speed exceeds v_blur = {v_blur_f} m/s at the last waypoint")
    if (
        v_blur_f is not None
        and np.linalg.norm(r0 - points[0]) < MERGE_TOLERANCE_M
        and np.linalg.norm(v0) > v_blur_f + 1e-9
    ):
        raise ProblemError("start.velocity_ned", f"speed exceeds v_blur = {v_blur_f} m/s on the first waypoint")
    return PlanningProblem(
        waypoints=points,
        u_max=u_max_f,
        v_max=v_max_f,
        v_blur=v_blur_f,
        switching_points=int(switching_points),
        start_position=r0,
        start_velocity=v0,
        end_velocity=v_end,
        min_thrust_up=min_up,
        gravity=gravity_v,
        notes=tuple(notes),
    )
