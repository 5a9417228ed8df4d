"""The planning problem of the seed paper, validated once at the door.

Everything downstream (SOCP, NLP, baselines, verifier) may then assume finite numbers, at
least two distinct consecutive waypoints and a vehicle that can hover.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from onboard.constants import GRAVITY_NED, MIN_SPEED_M_S
from onboard.decoding import FieldError

# The one gravity of the code base (m/s^2, standard value rounded as PX4 SIH uses it), and as a
# NED vector (down is +). Rooms that must not import planning/ take it from the mission side.
MERGE_TOLERANCE_M = 1e-3  # consecutive waypoints closer than this are one viewpoint
MAX_COORDINATE_M = 1.0e7  # a quarter of the Earth's circumference: beyond it, a typo
MAX_DRAG_PER_S = 10.0  # 1/s: a multicopter with more would not reach 1 m/s per g of thrust
# N/kg (about 100 g): no multicopter has more, so beyond it a typo. The solvers need the bound
# too: u_max**2 overflows a float from 1.4e154 on (a traceback, not a plan).
MAX_THRUST_N_PER_KG = 1000.0
# m/s, every speed limit (v_max, climb, descent, horizontal, per leg; not v_blur, below):
# below a millimetre per second (MIN_SPEED_M_S) or above a kilometre per second, a typo.
# Measured on a 3-point path: from v_max 1e20 the SOCP and stop-and-go lose the path (exit 1,
# "missed by 22 m"), below 1e-200 the durations overflow to NaN; a few in between fall back
# to stop-and-go.
MAX_SPEED_M_S = 1000.0
# m/s: a v_blur above this cannot bind (the speed box's diagonal is at most sqrt(3) x
# MAX_SPEED_M_S) and is taken as this; unbounded, 1e12 broke the SOCP (Clarabel
# NumericalError, a stop-and-go fallback 45 % slower), and below MIN_SPEED_M_S (refused)
# the NLP's Jacobian overflowed to inf.
V_BLUR_CAP_M_S = 10.0 * MAX_SPEED_M_S

FloatArray = NDArray[np.float64]


class ProblemError(FieldError):
    """The problem cannot be planned; ``field`` names the offending input."""


@dataclass(frozen=True)
class PlanningProblem:
    """Ordered waypoints (N x 3, local NED, m) and the limits to fly through them.

    ``u_max`` is specific thrust (N/kg); ``v_max`` bounds the north and east velocity at all
    times, and the vertical one too unless ``v_max_up`` (climb, ``-v_d``) or ``v_max_down``
    (descent, ``+v_d``) say otherwise: PX4 limits climb and descent separately
    (MPC_Z_VEL_MAX_UP / _DN), and without a vertical bound of its own the optimiser dives
    between viewpoints to borrow horizontal thrust. ``v_blur`` bounds the speed at every
    waypoint (``None``: no bound): one number for every waypoint, or an array of N, one per
    waypoint, so a later step can tighten single viewpoints (:attr:`waypoint_v_blur` gives
    the N bounds either way). ``min_thrust_up`` optionally keeps ``-u_z >= min_thrust_up`` so
    the rotors never idle.

    The airframe (:mod:`onboard.planning.dynamics`): ``drag_per_s`` is the linear drag per
    unit mass ``k`` in ``v' = u + g - k v`` (0: none); ``tilt_max_deg`` PX4's tilt limit
    (MPC_TILTMAX_AIR) as the thrust cone ``|u_xy| <= tan(tilt) (-u_z)`` (None: no cone);
    ``v_max_horizontal`` PX4's horizontal speed norm bound (MPC_XY_VEL_MAX) on
    ``|(v_n, v_e)|``, besides the per-axis box (None: no norm bound). Their defaults give the
    drag-free point mass of the seed paper.

    ``v_max_horizontal_legs`` (N,) optionally bounds ``|(v_n, v_e)|`` on each leg on its own:
    entry ``i`` on the leg that ends at waypoint ``i`` (entry 0: the leg from the start
    position), ``inf`` where a leg has no bound of its own, on top of ``v_max_horizontal``;
    so lanes can cruise under a camera's limit while transits between them sprint.
    ``v_max_vertical_legs`` (N,) likewise bounds ``|v_d|`` on each leg (0: level flight, so a
    lane keeps its altitude and its pictures their GSD; ``inf``: none of its own).
    """

    waypoints: FloatArray
    u_max: float
    v_max: float
    v_blur: float | FloatArray | None = None
    switching_points: int = 3
    start_position: FloatArray | None = None
    start_velocity: FloatArray | None = None
    end_velocity: FloatArray | None = None
    min_thrust_up: float = 0.0
    gravity: FloatArray = field(default_factory=lambda: np.array(GRAVITY_NED))
    notes: tuple[str, ...] = ()
    v_max_up: float | None = None
    v_max_down: float | None = None
    drag_per_s: float = 0.0
    tilt_max_deg: float | None = None
    v_max_horizontal: float | None = None
    v_max_horizontal_legs: FloatArray | None = None
    v_max_vertical_legs: FloatArray | None = None

    @property
    def waypoint_v_blur(self) -> FloatArray | None:
        """The speed bound at each waypoint (N,), or None without any."""
        if self.v_blur is None:
            return None
        if isinstance(self.v_blur, np.ndarray):
            return self.v_blur
        return np.full(self.n_waypoints, float(self.v_blur))

    @property
    def has_airframe(self) -> bool:
        """Drag or a tilt cone: not the seed paper's point mass (solvers take longer on it)."""
        return self.drag_per_s > 0.0 or self.tilt_max_deg is not None

    @property
    def v_up(self) -> float:
        """The climb-rate bound in force (m/s): ``v_max_up``, else ``v_max``."""
        return self.v_max if self.v_max_up is None else self.v_max_up

    @property
    def v_down(self) -> float:
        """The descent-rate bound in force (m/s): ``v_max_down``, else ``v_max``."""
        return self.v_max if self.v_max_down is None else self.v_max_down

    @property
    def velocity_lower(self) -> FloatArray:
        """Per-axis lower velocity bound (NED): ``(-v_max, -v_max, -v_up)``."""
        return np.array([-self.v_max, -self.v_max, -self.v_up])

    @property
    def velocity_upper(self) -> FloatArray:
        """Per-axis upper velocity bound (NED, down is +): ``(v_max, v_max, v_down)``."""
        return np.array([self.v_max, self.v_max, self.v_down])

    @property
    def n_waypoints(self) -> int:
        return int(self.waypoints.shape[0])

    @property
    def r0(self) -> FloatArray:
        return _given(self.start_position)

    @property
    def v0(self) -> FloatArray:
        return _given(self.start_velocity)

    @property
    def v_end(self) -> FloatArray:
        return _given(self.end_velocity)

    @property
    def starts_on_first_waypoint(self) -> bool:
        return bool(np.linalg.norm(self.r0 - self.waypoints[0]) < MERGE_TOLERANCE_M)


def _given(value: FloatArray | None) -> FloatArray:
    """A start or end state :func:`make_problem` always fills in."""
    assert value is not None, "PlanningProblem: build it with make_problem()"
    return value


def _vector(value: object, field_name: str, length: int = 3, *, finite: bool = True) -> FloatArray:
    kind = "finite numbers" if finite else "numbers"
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ProblemError(field_name, f"must be {length} {kind}") from None
    if array.shape != (length,):
        raise ProblemError(field_name, f"must be {length} numbers, got shape {array.shape}")
    if finite and not np.all(np.isfinite(array)):
        raise ProblemError(field_name, "must be finite (no NaN or inf)")
    return array


def _norm(vector: FloatArray) -> float:
    """Euclidean norm without overflow: ``np.linalg.norm`` of a finite 1e200 vector is inf
    with a RuntimeWarning, ``math.hypot`` is exact."""
    return math.hypot(*(float(c) for c in vector))


def _within_reach(array: FloatArray, field_name: str) -> None:
    if array.size and float(np.max(np.abs(array))) > MAX_COORDINATE_M:
        raise ProblemError(
            field_name, f"a coordinate is beyond {MAX_COORDINATE_M:g} m of the origin"
        )


def _scalar(value: object, field_name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ProblemError(field_name, "must be a number")
    try:
        number = float(value)
    except OverflowError:  # an int beyond the float range
        raise ProblemError(field_name, "must be finite (no NaN or inf)") from None
    if not math.isfinite(number):
        raise ProblemError(field_name, "must be finite (no NaN or inf)")
    return number


def _waypoints(waypoints: object) -> FloatArray:
    try:
        points = np.asarray(waypoints, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ProblemError("waypoints_ned", "must be a list of [n, e, d] triples") from None
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] == 0:
        raise ProblemError("waypoints_ned", f"must be N x 3, N >= 1, got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ProblemError("waypoints_ned", "must be finite (no NaN or inf)")
    _within_reach(points, "waypoints_ned")
    return points


def _above(value: object, name: str, least: float, message: str) -> float:
    number = _scalar(value, name)
    if number <= least:
        raise ProblemError(name, message)
    return number


def _optional_positive(value: float | None, name: str, message: str) -> float | None:
    return None if value is None else _speed(value, name, message)


def _speed(value: object, name: str, message: str) -> float:
    """A speed bound: ``message`` where it is not > 0, in the plausible range otherwise."""
    number = _above(value, name, 0.0, message)
    if not MIN_SPEED_M_S <= number <= MAX_SPEED_M_S:
        raise ProblemError(name, f"must be in [{MIN_SPEED_M_S:g}, {MAX_SPEED_M_S:g}] m/s")
    return number


def _v_blur(v_blur: object, n: int) -> tuple[float | FloatArray | None, bool]:
    """One bound for every waypoint, or one per waypoint (N,); and whether a bound above
    :data:`V_BLUR_CAP_M_S` was taken as that (it cannot bind: no speed limit reaches it)."""
    if v_blur is None:
        return None, False
    if np.ndim(v_blur) == 0:  # type: ignore[arg-type]  # any object: np.ndim says 0 for a scalar
        v_blur_f = _scalar(v_blur, "v_blur")
        if v_blur_f <= 0.0:
            raise ProblemError("v_blur", "must be > 0 (or null for no bound)")
        if v_blur_f < MIN_SPEED_M_S:
            raise ProblemError("v_blur", f"must be >= {MIN_SPEED_M_S:g} m/s (or null for no bound)")
        return min(v_blur_f, V_BLUR_CAP_M_S), v_blur_f > V_BLUR_CAP_M_S
    v_blur_each = _vector(v_blur, "v_blur", n)
    if np.any(v_blur_each < MIN_SPEED_M_S):
        bad = int(np.flatnonzero(v_blur_each < MIN_SPEED_M_S)[0])
        raise ProblemError(f"v_blur[{bad}]", f"must be >= {MIN_SPEED_M_S:g} m/s")
    return np.minimum(v_blur_each, V_BLUR_CAP_M_S), bool(np.any(v_blur_each > V_BLUR_CAP_M_S))


def _u_max(value: object, g: float) -> float:
    u_max = _above(value, "u_max", g, f"must be > {g:.2f} (the vehicle could not hover)")
    if u_max > MAX_THRUST_N_PER_KG:
        raise ProblemError("u_max", f"must be <= {MAX_THRUST_N_PER_KG:g} N/kg")
    return u_max


def _gravity(value: object) -> FloatArray:
    """Gravity in local NED points down: a gravity with a north, east or upward part is a
    frame mix-up (ENU's ``[0, 0, -9.81]``), not a planet, and the thrust cone, the
    ``min_thrust_up`` bound and the hover check all measure "up" as ``-u_z``."""
    gravity = _vector(value, "gravity_ned")
    if gravity[0] != 0.0 or gravity[1] != 0.0 or not 0.0 < gravity[2] < MAX_THRUST_N_PER_KG:
        raise ProblemError(
            "gravity_ned",
            f"must point down in local NED: [0, 0, g] with 0 < g < {MAX_THRUST_N_PER_KG:g} m/s^2",
        )
    return gravity


def _airframe(
    drag_per_s: float, tilt_max_deg: float | None, u_max: float, g: float
) -> tuple[float, float | None]:
    drag = _scalar(drag_per_s, "drag_per_s")
    if not 0.0 <= drag <= MAX_DRAG_PER_S:
        raise ProblemError("drag_per_s", f"must be in [0, {MAX_DRAG_PER_S:g}] 1/s")
    if tilt_max_deg is None:
        return drag, None
    tilt = _scalar(tilt_max_deg, "tilt_max_deg")
    if not 0.0 < tilt < 90.0:
        raise ProblemError("tilt_max_deg", "must be in (0, 90) degrees (or null for none)")
    if u_max * math.cos(math.radians(tilt)) < g:
        raise ProblemError(
            "tilt_max_deg",
            f"u_max = {u_max:g} N/kg cannot hover at the tilt limit {tilt:g} deg "
            f"(u_max cos(tilt) = {u_max * math.cos(math.radians(tilt)):.3f} < {g:.2f})",
        )
    return drag, tilt


def check_switching_points(switching_points: int) -> int:
    """The switching points per leg (K) as an int, or the refusal naming the field."""
    if isinstance(switching_points, bool) or not isinstance(switching_points, (int, np.integer)):
        raise ProblemError("switching_points", "must be an integer")
    if not 1 <= int(switching_points) <= 32:
        raise ProblemError("switching_points", "must be in [1, 32]")
    return int(switching_points)


def _merge_duplicates(
    points: FloatArray, v_blur: float | FloatArray | None
) -> tuple[FloatArray, float | FloatArray | None, list[str], list[int]]:
    """Consecutive viewpoints closer than :data:`MERGE_TOLERANCE_M` become one, which keeps
    the tighter speed bound."""
    notes: list[str] = []
    keep = [0]
    for i in range(1, points.shape[0]):
        if _norm(points[i] - points[keep[-1]]) < MERGE_TOLERANCE_M:
            notes.append(f"waypoint {i} duplicates waypoint {keep[-1]}: merged")
        else:
            keep.append(i)
    if isinstance(v_blur, np.ndarray):
        v_blur = _tightest(v_blur, points.shape[0], keep)
    return points[keep], v_blur, notes, keep


def _check_something_to_fly(points: FloatArray, start: FloatArray) -> None:
    """One viewpoint is a survey too (an area smaller than one picture): its one leg runs
    from the start, so only a start on it leaves nothing to fly."""
    if points.shape[0] < 2 and _norm(start - points[0]) < MERGE_TOLERANCE_M:
        raise ProblemError(
            "waypoints_ned",
            "needs at least 2 distinct waypoints, or one and a start.position_ned away from it",
        )


def _holding_thrust_excess(problem: PlanningProblem, velocity: FloatArray) -> str | None:
    """Why the thrust set cannot hold ``velocity`` against drag (``u = k v - g`` outside
    :func:`~onboard.planning.dynamics.in_thrust_set`, the planner's own set), or None if it
    can; the reason names the first of the ball, the tilt cone and the upward minimum that
    ``u`` leaves."""
    from onboard.planning.dynamics import in_thrust_set  # dynamics imports this module

    u = problem.drag_per_s * velocity - problem.gravity
    if bool(in_thrust_set(problem, u, rtol=1e-9)[0]):
        return None
    if _norm(u) > problem.u_max:
        return f"needs {_norm(u):.3g} N/kg of thrust to hold, more than u_max = {problem.u_max:g}"
    if problem.tilt_max_deg is not None and math.hypot(u[0], u[1]) > math.tan(
        math.radians(problem.tilt_max_deg)
    ) * -float(u[2]):
        return f"needs more tilt than tilt_max_deg = {problem.tilt_max_deg:g} to hold"
    return f"needs less upward thrust than min_thrust_up = {problem.min_thrust_up:g} to hold"


def _check_end_velocity_reachable(problem: PlanningProblem) -> None:
    """Under drag ``v' = k (h - v)`` with ``h = (u + g) / k`` in the convex set H of the
    velocities the thrust can hold: the velocity moves towards a point of H, so from a
    start in H it never leaves H, and an end velocity outside H is never reached. It was
    planned and failed as "no verified trajectory" (exit 1) after the SOCP had searched its
    whole time scale."""
    if problem.drag_per_s <= 0.0 or _holding_thrust_excess(problem, problem.v0) is not None:
        return
    why = _holding_thrust_excess(problem, problem.v_end)
    if why is not None:
        raise ProblemError(
            "end_velocity_ned",
            f"unreachable from the start against drag {problem.drag_per_s:g} /s: it {why}",
        )


def _checked_end_states(problem: PlanningProblem) -> PlanningProblem:
    """``problem``, once it has a leg to fly and its start and end velocities are inside the
    speed bounds (each refused by its own field otherwise)."""
    _check_something_to_fly(problem.waypoints, problem.r0)
    v_xy = problem.v_max_horizontal
    up_name = "v_max" if problem.v_max_up is None else "v_max_up"
    down_name = "v_max" if problem.v_max_down is None else "v_max_down"
    for name, vel in (("start.velocity_ned", problem.v0), ("end_velocity_ned", problem.v_end)):
        if np.max(np.abs(vel[:2])) > problem.v_max + 1e-9:
            raise ProblemError(name, f"a horizontal axis exceeds v_max = {problem.v_max} m/s")
        if vel[2] > problem.v_down + 1e-9:
            raise ProblemError(name, f"descends faster than {down_name} = {problem.v_down} m/s")
        if vel[2] < -problem.v_up - 1e-9:
            raise ProblemError(name, f"climbs faster than {up_name} = {problem.v_up} m/s")
        if v_xy is not None and math.hypot(vel[0], vel[1]) > v_xy + 1e-9:
            raise ProblemError(name, f"horizontal speed exceeds v_max_horizontal = {v_xy} m/s")
    _check_end_velocity_reachable(problem)
    blur = problem.waypoint_v_blur
    if blur is None:
        return problem
    if _norm(problem.v_end) > float(blur[-1]) + 1e-9:
        raise ProblemError(
            "end_velocity_ned", f"speed exceeds v_blur = {float(blur[-1])} m/s at the last waypoint"
        )
    if (
        _norm(problem.r0 - problem.waypoints[0]) < MERGE_TOLERANCE_M
        and _norm(problem.v0) > float(blur[0]) + 1e-9
    ):
        raise ProblemError(
            "start.velocity_ned",
            f"speed exceeds v_blur = {float(blur[0])} m/s on the first waypoint",
        )
    return problem


def make_problem(
    waypoints: object,
    *,
    u_max: float,
    v_max: float,
    v_blur: float | object | None = None,
    switching_points: int = 3,
    start_position: object | None = None,
    start_velocity: object | None = None,
    end_velocity: object | None = None,
    min_thrust_up: float = 0.0,
    gravity: object = GRAVITY_NED,
    v_max_up: float | None = None,
    v_max_down: float | None = None,
    drag_per_s: float = 0.0,
    tilt_max_deg: float | None = None,
    v_max_horizontal: float | None = None,
    v_max_horizontal_legs: object | None = None,
    v_max_vertical_legs: object | None = None,
) -> PlanningProblem:
    """Validate raw inputs into a :class:`PlanningProblem`.

    Consecutive duplicate waypoints are merged (a zero-length leg has no minimum-time
    solution with a speed bound of zero duration) and the merge is reported in ``notes``.
    """
    points = _waypoints(waypoints)
    gravity_v = _gravity(gravity)
    g = _norm(gravity_v)
    u_max_f = _u_max(u_max, g)
    v_max_f = _speed(v_max, "v_max", "must be > 0")
    up_bound, down_bound, v_xy = _speed_bounds(v_max_up, v_max_down, v_max_horizontal)
    blur, blur_capped = _v_blur(v_blur, points.shape[0])
    drag, tilt = _airframe(drag_per_s, tilt_max_deg, u_max_f, g)
    n_given = points.shape[0]
    points, blur, notes, keep = _merge_duplicates(points, blur)
    if blur_capped:
        notes.append(
            f"v_blur above {V_BLUR_CAP_M_S:g} m/s cannot bind: taken as {V_BLUR_CAP_M_S:g}"
        )
    legs_xy, legs_z = _per_leg_bounds(v_max_horizontal_legs, v_max_vertical_legs, n_given, keep)
    r0, v0, v_end = _boundary_states(points[0], start_position, start_velocity, end_velocity)
    _level_where_bound_zero(legs_z, np.vstack([r0, points]))
    return _checked_end_states(
        PlanningProblem(
            waypoints=points,
            u_max=u_max_f,
            v_max=v_max_f,
            v_blur=blur,
            switching_points=check_switching_points(switching_points),
            start_position=r0,
            start_velocity=v0,
            end_velocity=v_end,
            min_thrust_up=_min_thrust_up(min_thrust_up, g),
            gravity=gravity_v,
            notes=tuple(notes),
            v_max_up=up_bound,
            v_max_down=down_bound,
            drag_per_s=drag,
            tilt_max_deg=tilt,
            v_max_horizontal=v_xy,
            v_max_horizontal_legs=legs_xy,
            v_max_vertical_legs=legs_z,
        )
    )


def _per_leg_bounds(
    horizontal: object | None, vertical: object | None, n_given: int, keep: list[int]
) -> tuple[FloatArray | None, FloatArray | None]:
    """The per-leg speed bounds, validated against the ``n_given`` waypoints as given; where
    duplicates were merged (``keep``), a merged viewpoint's zero-length legs give way to the
    tightest bound among them."""
    legs_xy = _leg_bounds(horizontal, n_given)
    legs_z = _leg_bounds(vertical, n_given, "v_max_vertical_legs", zero=True)
    return _tightest(legs_xy, n_given, keep), _tightest(legs_z, n_given, keep)


def _speed_bounds(
    v_max_up: float | None, v_max_down: float | None, v_max_horizontal: float | None
) -> tuple[float | None, float | None, float | None]:
    """PX4's climb and descent rates and horizontal speed norm, each optional."""
    up, down = (
        _optional_positive(bound, name, "must be > 0 m/s (or null for v_max)")
        for bound, name in ((v_max_up, "v_max_up"), (v_max_down, "v_max_down"))
    )
    horizontal = _optional_positive(
        v_max_horizontal, "v_max_horizontal", "must be > 0 m/s (or null for none)"
    )
    return up, down, horizontal


def _boundary_states(
    first_waypoint: FloatArray,
    start_position: object | None,
    start_velocity: object | None,
    end_velocity: object | None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Start position (default: the first waypoint, within reach), start and end velocity
    (default: at rest)."""
    r0 = (
        first_waypoint.copy()
        if start_position is None
        else _vector(start_position, "start.position_ned")
    )
    _within_reach(r0, "start.position_ned")
    v0 = np.zeros(3) if start_velocity is None else _vector(start_velocity, "start.velocity_ned")
    v_end = np.zeros(3) if end_velocity is None else _vector(end_velocity, "end_velocity_ned")
    return r0, v0, v_end


def _min_thrust_up(value: float, g: float) -> float:
    min_up = _scalar(value, "min_thrust_up")
    if not 0.0 <= min_up < g:
        raise ProblemError("min_thrust_up", f"must be in [0, {g:.2f})")
    return min_up


def _leg_bounds(
    value: object | None, n: int, name: str = "v_max_horizontal_legs", zero: bool = False
) -> FloatArray | None:
    """A bound per leg: N numbers > 0 (>= 0 with ``zero``), ``inf`` allowed (none of its own)."""
    if value is None:
        return None
    array = _vector(value, name, n, finite=False)
    bad = np.flatnonzero(~(array >= 0.0) if zero else ~(array > 0.0))  # NaN too
    if bad.size:
        least = ">= 0" if zero else "> 0"
        raise ProblemError(f"{name}[{int(bad[0])}]", f"must be {least} m/s (inf: none)")
    finite = np.isfinite(array) & (array != 0.0)
    bad = np.flatnonzero(finite & ((array < MIN_SPEED_M_S) | (array > MAX_SPEED_M_S)))
    if bad.size:
        raise ProblemError(
            f"{name}[{int(bad[0])}]",
            f"must be in [{MIN_SPEED_M_S:g}, {MAX_SPEED_M_S:g}] m/s (inf: none)",
        )
    return array


def _tightest(bounds: FloatArray | None, n: int, keep: list[int]) -> FloatArray | None:
    """Per-waypoint (or per-leg) bounds after a merge: each kept one takes its group's least."""
    if bounds is None:
        return None
    groups = np.cumsum(np.isin(np.arange(n), keep)) - 1
    merged = np.full(len(keep), np.inf)
    np.minimum.at(merged, groups, bounds)
    return merged


def _level_where_bound_zero(legs_z: FloatArray | None, path: FloatArray) -> None:
    """A leg held at ``|v_d| <= 0`` must not climb or descend (path: start, then waypoints)."""
    if legs_z is None:
        return
    climb = np.abs(np.diff(path[:, 2]))
    bad = np.flatnonzero((legs_z == 0.0) & (climb > MERGE_TOLERANCE_M))
    if bad.size:
        i = int(bad[0])
        raise ProblemError(
            f"v_max_vertical_legs[{i}]",
            f"0 holds the leg level, but it changes altitude by {climb[i]:.3g} m",
        )
