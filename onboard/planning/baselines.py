"""What the planner is measured against: bang-singular-bang and the conventional survey.

Both are solved on the very :class:`PlanningProblem` the planner gets and return
:class:`PiecewiseThrustTrajectory` objects that the verifier can check like any plan.

Bang-singular-bang (the seed paper's benchmark, after LaValle): each axis is driven on its
own, so the kinematic acceleration ``a = u + g`` lives in an axis-aligned box. The rotors can
give any ``u`` with ``|u| <= u_max``, i.e. ``a`` in the ball of radius ``u_max`` centred on
``g``. The box is centred on hover (``a = 0``: gravity compensated first, then each axis gets
``|a_i| <= b_i``), and is the largest such box whose every corner stays inside the ball:
``sum_i (b_i + |g_i|)^2 <= u_max^2``. An axis the mission never moves along (every waypoint
and the start share its coordinate, and the start and end velocities have no component on
it) gets ``b_i = 0``; the others share one half-width ``b``. For the paper's level grid
(x, y free, z held) this is ``2 b^2 + g^2 = u_max^2``, i.e. the square inscribed in the
horizontal disc of radius ``sqrt(u_max^2 - g^2)`` that the NLP may use: the paper's
comparison of "the extremities of the input hypercube" against "the entire surface of the
hypersphere". A box centred on ``g`` (``|u_i| <= u_max / sqrt(3)``) is not usable: it cannot
hover. With free piece durations and the box as bounds the optimiser picks bang or singular
per axis and piece; the paper uses 3 switching points per leg for both methods.

Conventional (QGroundControl survey flown in PX4 mission mode): lanes at constant speed
``min(v_blur, v_max)`` with a turnaround distance beyond each lane end to get up to speed and
to stop; transits and stray viewpoints flown stop-to-stop along straight lines at up to
``v_max``; trapezoidal speed profiles at ``a_max``, by default ``sqrt(u_max^2 - g^2)`` (full
thrust on a level segment) or PX4's ``MPC_ACC_HOR`` default of 3 m/s^2.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from onboard.planning.dynamics import AccelerationBox, in_thrust_set
from onboard.planning.legs import axis_acceleration, cruise_speed_cap
from onboard.planning.lines import phase_distance, ramp_time, rest_to_rest
from onboard.planning.nlp import IpoptValue
from onboard.planning.problem import FloatArray, PlanningProblem
from onboard.planning.reference import ShootingResult, refine_guess, solve_shooting
from onboard.planning.trajectory import PiecewiseThrustTrajectory

PX4_MPC_ACC_HOR_DEFAULT = 3.0  # m/s^2, PX4 v1.16 default horizontal acceleration
QGC_TURNAROUND_M = 10.0  # m, QGroundControl's default survey turnaround distance
BSB_SWITCHING_POINTS = 3  # the paper's choice for both methods
LANE_ANGLE_TOLERANCE_RAD = math.radians(1.0)


# --- bang-singular-bang ----------------------------------------------------------------


def active_axes(problem: PlanningProblem) -> tuple[bool, bool, bool]:
    """The axes along which the mission has to move at all."""
    points = np.vstack((problem.r0[None, :], problem.waypoints))
    spread = np.ptp(points, axis=0)
    # Any displacement at all makes an axis active: a box of zero width could not reach it.
    moving = (spread > 1e-9) | (np.abs(problem.v0) > 1e-9) | (np.abs(problem.v_end) > 1e-9)
    return (bool(moving[0]), bool(moving[1]), bool(moving[2]))


def acceleration_box(problem: PlanningProblem) -> AccelerationBox:
    """The largest hover-centred acceleration box inside the thrust ball (module docstring).

    The worst corner pushes every active axis against gravity, so ``b`` solves
    ``sum_active (b + |g_i|)^2 + sum_inactive g_i^2 = u_max^2`` (for any gravity vector). A
    ``min_thrust_up`` further caps ``b_z`` so that ``-u_z = g_z - a_z`` never drops below it.
    """
    g = np.abs(np.asarray(problem.gravity, dtype=float))
    active = np.array(active_axes(problem))
    if not np.any(active):
        raise ValueError("waypoints_ned: the mission never moves; nothing to plan")
    # Largest b with sum over active axes of (b + g_i)^2 + sum over inactive g_i^2 <= u_max^2
    # (monotone in b: bisect, exact to machine precision).
    budget = problem.u_max**2 - float(np.sum(g[~active] ** 2))

    def worst(b: float) -> float:
        return float(np.sum((b + g[active]) ** 2))

    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))
    gravity = np.asarray(problem.gravity, dtype=float)

    def fits(b: float) -> bool:
        if worst(b) > budget:
            return False
        if problem.tilt_max_deg is None:
            return True
        # every corner of the box, as a thrust, inside PX4's tilt cone too
        corners = signs * np.where(active, b, 0.0) - gravity
        return bool(np.all(in_thrust_set(problem, corners, rtol=1e-12)))

    lo, hi = 0.0, problem.u_max
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if fits(mid):
            lo = mid
        else:
            hi = mid
    half = np.where(active, lo, 0.0)
    if active[2] and problem.min_thrust_up > 0.0:
        half[2] = min(half[2], float(problem.gravity[2]) - problem.min_thrust_up)
    return AccelerationBox(half_width=half)


def _straight_line_limits(
    problem: PlanningProblem, direction: FloatArray, box: AccelerationBox
) -> tuple[float, float]:
    """Acceleration and speed along ``direction`` that keep every axis in its box.

    The speed box is the problem's (``v_max`` horizontally, ``v_max_up``/``v_max_down``
    vertically, by the sign of the direction's down component).
    """
    accel = math.inf
    for i in range(3):
        # an inactive axis (zero width) has no displacement beyond 1e-9 m to cover
        if abs(direction[i]) > 1e-12 and box.half_width[i] > 0.0:
            accel = min(accel, float(box.half_width[i]) / abs(direction[i]))
    return accel, cruise_speed_cap(problem, direction, accel)


def _rest_to_rest_guess(
    problem: PlanningProblem, box: AccelerationBox
) -> PiecewiseThrustTrajectory:
    """Stop on every waypoint, straight lines, trapezoids inside the box: a feasible start."""
    g = np.asarray(problem.gravity, dtype=float)
    dts: list[float] = []
    thrusts: list[FloatArray] = []
    wp_index: list[int] = []
    position = problem.r0
    for i, target in enumerate(problem.waypoints):
        if i == 0 and problem.starts_on_first_waypoint:
            wp_index.append(-1)
            continue
        delta = target - position
        length = float(np.linalg.norm(delta))
        direction = delta / length
        accel, speed = _straight_line_limits(problem, direction, box)
        for dt, a, _ in rest_to_rest(length, speed, accel, problem.drag_per_s):
            dts.append(dt)
            thrusts.append(a * direction - g)
        wp_index.append(len(dts) - 1)
        position = target
    return PiecewiseThrustTrajectory(
        start_position=problem.r0,
        start_velocity=np.zeros(3),
        dt=np.asarray(dts),
        thrust=np.asarray(thrusts),
        waypoint_piece_index=tuple(wp_index),
        gravity=g,
        drag_per_s=problem.drag_per_s,
    )


def bang_singular_bang_result(
    problem: PlanningProblem,
    switching_points: int = BSB_SWITCHING_POINTS,
    *,
    time_limit_s: float | None = None,
) -> ShootingResult:
    """:func:`bang_singular_bang` with IPOPT's status, iterations and timings; IPOPT stops
    at ``time_limit_s`` of wall clock (``ReferenceSolveError``, as on any failure)."""
    if switching_points < 1:
        raise ValueError("switching_points: must be >= 1")
    box = acceleration_box(problem)
    warm = _rest_to_rest_guess(problem, box)
    guess = refine_guess(warm, switching_points + 1)
    # The rest-to-rest guess starts from rest; the NLP starts from the problem's state.
    options: dict[str, IpoptValue] | None = (
        None if time_limit_s is None else {"max_wall_time": max(time_limit_s, 1e-3)}
    )
    return solve_shooting(problem, guess, box, what="bang-singular-bang", ipopt_options=options)


def bang_singular_bang(
    problem: PlanningProblem, switching_points: int = BSB_SWITCHING_POINTS
) -> PiecewiseThrustTrajectory:
    """Minimum time with per-axis box thrust, ``switching_points + 1`` pieces per leg."""
    return bang_singular_bang_result(problem, switching_points).trajectory


# --- conventional survey -------------------------------------------------------------


def segment_acceleration(problem: PlanningProblem, direction: FloatArray, a_max: float) -> float:
    """Largest ``a <= a_max`` whose accelerating and braking thrust along ``direction`` fits.

    ``|±a d - g|^2 = a^2 ∓ 2 a d·g + g^2 <= u_max^2``, ``-u_z >= min_thrust_up`` and the tilt
    cone: level segments get ``sqrt(u_max^2 - g^2)`` (or ``g tan(tilt)``), climbs less.
    """
    return min(a_max, axis_acceleration(problem, direction))


def detect_lanes(
    waypoints: FloatArray, angle_tolerance_rad: float = LANE_ANGLE_TOLERANCE_RAD
) -> list[tuple[int, int]]:
    """Lanes ``(first, last)`` (inclusive waypoint indices) found from the waypoint order.

    Consecutive segments pointing the same way form a run; the runs parallel (either sense)
    to the dominant run (most segments, then longest) are lanes, the others transits. Two
    lanes meeting head-on (a reversal, no transit) share a viewpoint: it ends the first.
    """
    n = waypoints.shape[0]
    if n < 2:
        return []
    seg = np.diff(waypoints, axis=0)
    length = np.linalg.norm(seg, axis=1)
    unit = seg / length[:, None]
    cos_tol = math.cos(angle_tolerance_rad)
    runs: list[tuple[int, int]] = []  # segment index ranges, inclusive
    start = 0
    for k in range(1, seg.shape[0]):
        if float(unit[k] @ unit[k - 1]) < cos_tol:
            runs.append((start, k - 1))
            start = k
    runs.append((start, seg.shape[0] - 1))
    dominant = max(
        runs, key=lambda run: (run[1] - run[0], float(np.sum(length[run[0] : run[1] + 1])))
    )
    axis = unit[dominant[0]]
    lanes: list[tuple[int, int]] = []
    for a, b in runs:
        if abs(float(unit[a] @ axis)) < cos_tol:
            continue
        first, last = a, b + 1
        if lanes and lanes[-1][1] == first:
            first += 1
        if first < last:
            lanes.append((first, last))
    return lanes


def _check_straight(points: FloatArray, first: int, last: int) -> None:
    """A lane is flown as one straight line: its viewpoints must lie on it, in order."""
    direction = points[-1] - points[0]
    direction = direction / np.linalg.norm(direction)
    offsets = points - points[0]
    along = offsets @ direction
    off_line = np.linalg.norm(offsets - along[:, None] * direction, axis=1)
    if np.max(off_line) > 1e-6 or np.any(np.diff(along) <= 0.0):
        raise ValueError(
            f"lanes: ({first}, {last}) is not a straight run of viewpoints in flying order"
        )


@dataclass(frozen=True)
class ConventionalSurvey:
    """The conventional survey's trajectory; ``lanes`` as inclusive waypoint index pairs."""

    trajectory: PiecewiseThrustTrajectory
    lanes: tuple[tuple[int, int], ...]
    cruise_speed: float
    a_max: float
    turnaround_m: float

    @property
    def duration(self) -> float:
        return self.trajectory.duration


def _lane_table(
    problem: PlanningProblem, lanes: Sequence[tuple[int, int]] | None
) -> tuple[list[tuple[int, int]], dict[int, int]]:
    """The lanes (detected unless given), checked, and each lane's last viewpoint by its first."""
    lane_list = (
        detect_lanes(problem.waypoints) if lanes is None else [(int(a), int(b)) for a, b in lanes]
    )
    lane_at: dict[int, int] = {}
    previous_last = -1
    for first, last in lane_list:
        if not 0 <= first < last < problem.n_waypoints:
            raise ValueError(f"lanes: ({first}, {last}) is not a waypoint range")
        if first <= previous_last:
            raise ValueError(f"lanes: ({first}, {last}) overlaps or precedes the lane before it")
        _check_straight(problem.waypoints[first : last + 1], first, last)
        lane_at[first] = last
        previous_last = last
    return lane_list, lane_at


@dataclass
class _Flight:
    """The conventional survey's pieces as they are flown: kinematic accelerations."""

    problem: PlanningProblem
    a_nominal: float
    position: FloatArray
    dts: list[float] = field(default_factory=list)
    accels: list[FloatArray] = field(default_factory=list)

    def brake(self, velocity: FloatArray) -> None:
        """Stop first if the vehicle is moving."""
        speed0 = float(np.linalg.norm(velocity))
        if speed0 <= 1e-9:
            return
        drag = self.problem.drag_per_s
        heading = velocity / speed0
        brake = segment_acceleration(self.problem, heading, self.a_nominal + drag * speed0)
        t_brake = ramp_time(drag, speed0, 0.0, -brake)
        self.dts.append(t_brake)
        self.accels.append(-brake * heading)
        self.position = self.position + phase_distance(drag, speed0, -brake, t_brake) * heading

    def fly(self, points: Sequence[FloatArray], v_cap: float) -> list[int]:
        """Rest-to-rest along the polyline ``points`` (collinear); piece ends at each point."""
        problem, drag = self.problem, self.problem.drag_per_s
        start, end = points[0], points[-1]
        delta = end - start
        length = float(np.linalg.norm(delta))
        if length <= 1e-9:
            self.position = end
            return [len(self.dts) - 1] * (len(points) - 1)
        direction = delta / length
        # PX4 limits the kinematic acceleration to a_max and adds the thrust that beats drag:
        # a constant-thrust phase gets a_max plus the drag at cruise speed
        accel = segment_acceleration(problem, direction, self.a_nominal + drag * v_cap)
        v_cap = min(v_cap, cruise_speed_cap(problem, direction, accel))  # speed bounds, drag
        arcs = [float((p - start) @ direction) for p in points[1:]]
        ends: list[int] = []
        while len(ends) < len(arcs) and arcs[len(ends)] <= 1e-9:
            ends.append(len(self.dts) - 1)  # on the polyline's start: reached by the last piece
        for dt, a, travelled in rest_to_rest(length, v_cap, accel, drag, arcs):
            self.dts.append(dt)
            self.accels.append(a * direction)
            while len(ends) < len(arcs) and travelled >= arcs[len(ends)] - 1e-9:
                ends.append(len(self.dts) - 1)
        while len(ends) < len(arcs):
            ends.append(len(self.dts) - 1)
        self.position = end
        return ends

    def survey(self, lane_at: dict[int, int], cruise: float, turnaround_m: float) -> list[int]:
        """Every lane at ``cruise`` between its turnarounds, every viewpoint on no lane
        stop-to-stop; the piece each viewpoint ends (-1: the start, on the first viewpoint)."""
        problem = self.problem
        wp_index: list[int] = [-2] * problem.n_waypoints
        i = 0
        if problem.starts_on_first_waypoint and 0 not in lane_at:
            wp_index[0] = -1
            i = 1
        while i < problem.n_waypoints:
            if i not in lane_at:
                (wp_index[i],) = self.fly([self.position, problem.waypoints[i]], problem.v_max)
                i += 1
                continue
            last = lane_at[i]
            lane_dir = problem.waypoints[last] - problem.waypoints[i]
            lane_dir = lane_dir / np.linalg.norm(lane_dir)
            entry = problem.waypoints[i] - turnaround_m * lane_dir
            exit_point = problem.waypoints[last] + turnaround_m * lane_dir
            self.fly([self.position, entry], problem.v_max)
            ends = self.fly([entry, *problem.waypoints[i : last + 1], exit_point], cruise)
            wp_index[i : last + 1] = ends[:-1]
            i = last + 1
        return wp_index


def conventional_survey(
    problem: PlanningProblem,
    a_max: float | None = None,
    *,
    turnaround_m: float = QGC_TURNAROUND_M,
    lanes: Sequence[tuple[int, int]] | None = None,
) -> ConventionalSurvey:
    """Fly the survey the way QGroundControl plans it and PX4 mission mode flies it.

    The vehicle first stops (if it is moving), then for every lane flies stop-to-stop to the
    turnaround point ``turnaround_m`` before the lane, accelerates, crosses the lane at
    ``min(v_blur, v_max)`` and stops ``turnaround_m`` beyond it (a turnaround too short to
    reach cruise speed leaves the lane's ends slower, never faster). Viewpoints on no lane are
    visited stop-to-stop. It starts from the problem's start state and ends at rest after
    the last lane's turnaround, past the last viewpoint.
    """
    g = np.asarray(problem.gravity, dtype=float)
    horizontal_full = math.sqrt(problem.u_max**2 - float(g @ g))
    a_nominal = horizontal_full if a_max is None else float(a_max)
    if not math.isfinite(a_nominal) or a_nominal <= 0.0:
        raise ValueError("a_max: must be a positive number")
    if not math.isfinite(turnaround_m) or turnaround_m < 0.0:
        raise ValueError("turnaround_m: must be >= 0")
    blur = problem.waypoint_v_blur
    cruise = problem.v_max if blur is None else min(float(np.min(blur)), problem.v_max)
    lane_list, lane_at = _lane_table(problem, lanes)
    if np.linalg.norm(problem.v_end) > 1e-9:
        raise ValueError("end_velocity_ned: the conventional survey ends at rest")
    flight = _Flight(problem, a_nominal, problem.r0.astype(float))
    flight.brake(problem.v0)
    wp_index = flight.survey(lane_at, cruise, turnaround_m)
    trajectory = PiecewiseThrustTrajectory(
        start_position=problem.r0.copy(),
        start_velocity=problem.v0.copy(),
        dt=np.asarray(flight.dts),
        thrust=np.asarray(flight.accels) - g,
        waypoint_piece_index=tuple(wp_index),
        gravity=g.copy(),
        drag_per_s=problem.drag_per_s,
    )
    return ConventionalSurvey(
        trajectory=trajectory,
        lanes=tuple(lane_list),
        cruise_speed=cruise,
        a_max=a_nominal,
        turnaround_m=turnaround_m,
    )
