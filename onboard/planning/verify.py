"""The independent check every trajectory passes before it may fly.

It re-integrates the pieces from the problem's own start state, with the problem's drag,
by its own fine RK4 (:func:`dynamics.rk4_transition`, 4096 steps per piece; it never calls
the closed form the solvers and the trajectory class use), so a bug in an optimiser's knot
states, in the trajectory class, in the closed form or in a re-shoot cannot hide: what is
checked is what the streamer will sample. On a constant-thrust piece the velocity runs along
the straight segment between its knot velocities (with or without drag; the argument is in
:mod:`onboard.planning.dynamics`), so every convex speed bound checked at the knots (the axis
box, the horizontal norm, the vertical rates) holds at every instant.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from onboard.planning.dynamics import rk4_transition, tilt_tangent
from onboard.planning.leg_speed import leg_speed_failures, sampled_leg_speed_failures
from onboard.planning.problem import PlanningProblem
from onboard.planning.trajectory import PiecewiseThrustTrajectory, SampledTrajectory

THRUST_RTOL = 1e-6  # |u| <= u_max (1 + THRUST_RTOL)
SPEED_RTOL = 1e-6  # axis speeds and waypoint speeds, relative
END_VELOCITY_TOL = 1e-3  # m/s
START_TOL = 1e-6  # m, m/s: the trajectory must start where the problem says


@dataclass(frozen=True)
class VerificationReport:
    """What the re-simulation found; ``ok`` only if ``failures`` is empty."""

    ok: bool
    failures: tuple[str, ...]
    max_waypoint_error_m: float
    max_thrust_ratio: float  # max |u| / u_max
    max_axis_speed: float  # m/s, any axis, any time
    max_horizontal_axis_speed: float  # m/s, max |v_n|, |v_e| (against v_max)
    max_climb_speed: float  # m/s, max -v_d (against v_max_up); <= 0 if it never climbs
    max_descent_speed: float  # m/s, max +v_d (against v_max_down); <= 0 if it never descends
    max_waypoint_speed: float  # m/s, over the waypoints
    end_velocity_error: float  # m/s
    min_thrust_up: float  # N/kg, min of -u_z (for the rotors-never-idle bound)
    duration_s: float
    n_pieces: int
    position_tol_m: float
    max_tilt_deg: float = float("nan")  # max angle of the thrust from the vertical (up)
    max_horizontal_speed: float = float("nan")  # m/s, max |(v_n, v_e)| (v_max_horizontal)
    drag_per_s: float = 0.0  # the drag the re-simulation used

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["failures"] = list(self.failures)
        return {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in data.items()
        }


def _speed_extremes(velocities: np.ndarray) -> tuple[float, float, float]:
    """Largest |v_n|, |v_e|; largest climb (-v_d) and descent (+v_d) rates, NaN-propagating.

    The vertical box is asymmetric (PX4 climbs faster than it may descend), so each sense of
    v_d is checked against its own bound.
    """
    v = np.asarray(velocities, dtype=float).reshape(-1, 3)
    if v.shape[0] == 0:
        return 0.0, 0.0, 0.0
    return (float(np.max(np.abs(v[:, :2]))), float(np.max(-v[:, 2])), float(np.max(v[:, 2])))


def _tilt_deg(thrust: np.ndarray, u_max: float) -> float:
    """Largest angle between a thrust and straight up (NED: -z), degrees.

    A thrust of (nearly) zero has no direction; below 1e-3 u_max it is left out.
    """
    u = np.asarray(thrust, dtype=float).reshape(-1, 3)
    u = u[np.linalg.norm(u, axis=1) > 1e-3 * u_max]
    if u.shape[0] == 0:
        return 0.0
    return float(np.max(np.degrees(np.arctan2(np.linalg.norm(u[:, :2], axis=1), -u[:, 2]))))


def _tilt_excess(problem: PlanningProblem, thrust: np.ndarray) -> float:
    """Largest ``|u_xy| - tan(tilt_max) (-u_z)`` over ``u_max``: <= 0 inside PX4's cone."""
    tan_tilt = tilt_tangent(problem)
    u = np.asarray(thrust, dtype=float).reshape(-1, 3)
    if tan_tilt is None or u.shape[0] == 0:
        return -math.inf
    return float(np.max(np.linalg.norm(u[:, :2], axis=1) + tan_tilt * u[:, 2]) / problem.u_max)


def _horizontal_speed(velocities: np.ndarray) -> float:
    v = np.asarray(velocities, dtype=float).reshape(-1, 3)
    return float(np.max(np.hypot(v[:, 0], v[:, 1]))) if v.shape[0] else 0.0


def _limits_failures(
    problem: PlanningProblem,
    *,
    wp_error: float,
    thrust_ratio: float,
    velocities: np.ndarray,
    wp_speeds: np.ndarray,
    end_error: float,
    min_up: float,
    position_tol_m: float,
    tilt_deg: float,
    tilt_excess: float,
) -> list[str]:
    failures: list[str] = []
    # checked in the cone's own form, |u_xy| <= tan (-u_z), to THRUST_RTOL of u_max
    if problem.tilt_max_deg is not None and not tilt_excess <= THRUST_RTOL:
        failures.append(
            f"tilt {tilt_deg:.6g} deg exceeds tilt_max_deg = {problem.tilt_max_deg}"
            f" (|u_xy| over the cone by {tilt_excess * problem.u_max:.3g} N/kg)"
        )
    if problem.v_max_horizontal is not None:
        horizontal_norm = _horizontal_speed(velocities)
        if not horizontal_norm <= problem.v_max_horizontal * (1.0 + SPEED_RTOL):
            failures.append(
                f"horizontal speed {horizontal_norm:.7g} m/s exceeds "
                f"v_max_horizontal = {problem.v_max_horizontal}"
            )
    if not wp_error <= position_tol_m:
        failures.append(f"waypoint missed by {wp_error:.4g} m (tolerance {position_tol_m} m)")
    if not thrust_ratio <= 1.0 + THRUST_RTOL:
        failures.append(f"thrust {thrust_ratio:.7g} x u_max exceeds u_max = {problem.u_max}")
    horizontal, climb, descent = _speed_extremes(velocities)
    if not horizontal <= problem.v_max * (1.0 + SPEED_RTOL):
        failures.append(f"axis speed {horizontal:.7g} m/s exceeds v_max = {problem.v_max}")
    up_name = "v_max" if problem.v_max_up is None else "v_max_up"
    down_name = "v_max" if problem.v_max_down is None else "v_max_down"
    if not climb <= problem.v_up * (1.0 + SPEED_RTOL):
        failures.append(f"climb speed {climb:.7g} m/s exceeds {up_name} = {problem.v_up}")
    if not descent <= problem.v_down * (1.0 + SPEED_RTOL):
        failures.append(f"descent speed {descent:.7g} m/s exceeds {down_name} = {problem.v_down}")
    bounds = problem.waypoint_v_blur
    if bounds is not None:
        speeds = np.asarray(wp_speeds, dtype=float)
        over = ~(speeds <= bounds * (1.0 + SPEED_RTOL))
        if np.any(over):
            i = int(np.flatnonzero(over)[0])
            failures.append(
                f"waypoint {i} speed {speeds[i]:.7g} m/s exceeds v_blur = "
                f"{bounds[i]:g}" + (f" ({int(np.sum(over))} waypoints)" if np.sum(over) > 1 else "")
            )
    if not end_error <= END_VELOCITY_TOL:
        failures.append(f"end velocity off by {end_error:.4g} m/s")
    if problem.min_thrust_up > 0.0 and not min_up >= problem.min_thrust_up * (1.0 - THRUST_RTOL):
        failures.append(
            f"upward thrust {min_up:.6g} N/kg below min_thrust_up = {problem.min_thrust_up}"
        )
    return failures


def _shape_failures(
    problem: PlanningProblem, dt: np.ndarray, thrust: np.ndarray, index: tuple[int, ...]
) -> list[str]:
    """What makes the pieces impossible to integrate at all."""
    failures: list[str] = []
    n = int(dt.shape[0])
    if not (np.all(np.isfinite(dt)) and np.all(np.isfinite(thrust))):
        failures.append("non-finite piece duration or thrust")
    elif np.any(dt < 0.0):
        failures.append("negative piece duration")
    if thrust.shape[0] != n:
        failures.append("dt and thrust have different numbers of pieces")
    if len(index) != problem.n_waypoints:
        failures.append(f"{len(index)} waypoint indices for {problem.n_waypoints} waypoints")
    elif any(b <= a for a, b in itertools.pairwise(index)) or (
        index and (index[0] < -1 or index[-1] >= n)
    ):
        failures.append("waypoint_piece_index must increase strictly within the pieces")
    return failures


def _model_failures(problem: PlanningProblem, trajectory: PiecewiseThrustTrajectory) -> list[str]:
    """The trajectory must start in the problem's state and integrate the problem's model."""
    failures: list[str] = []
    if np.linalg.norm(np.asarray(trajectory.start_position) - problem.r0) > START_TOL:
        failures.append("trajectory does not start at the problem's start position")
    if np.linalg.norm(np.asarray(trajectory.start_velocity) - problem.v0) > START_TOL:
        failures.append("trajectory does not start with the problem's start velocity")
    if np.linalg.norm(np.asarray(trajectory.gravity) - problem.gravity) > 1e-9:
        failures.append("trajectory integrates a different gravity than the problem")
    if abs(float(getattr(trajectory, "drag_per_s", 0.0)) - problem.drag_per_s) > 1e-12:
        failures.append(
            f"trajectory integrates drag {trajectory.drag_per_s} 1/s, the problem "
            f"has drag_per_s = {problem.drag_per_s}"
        )
    return failures


def _integrate(
    problem: PlanningProblem, dt: np.ndarray, thrust: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Knot positions and velocities (n + 1, 3), one piece at a time from the problem's start
    state, by the RK4 maps of [r, v, a] per axis (the same map for the three axes)."""
    n = int(dt.shape[0])
    maps = rk4_transition(problem.drag_per_s, dt).tolist() if n else []
    gx, gy, gz = (float(c) for c in problem.gravity)
    rx, ry, rz = (float(c) for c in problem.r0)
    vx, vy, vz = (float(c) for c in problem.v0)
    knot_r = np.empty((n + 1, 3))
    knot_v = np.empty((n + 1, 3))
    knot_r[0] = (rx, ry, rz)
    knot_v[0] = (vx, vy, vz)
    for k in range(n):
        (m00, m01, m02), (m10, m11, m12), _ = maps[k]
        ax = float(thrust[k, 0]) + gx
        ay = float(thrust[k, 1]) + gy
        az = float(thrust[k, 2]) + gz
        rx, vx = m00 * rx + m01 * vx + m02 * ax, m10 * rx + m11 * vx + m12 * ax
        ry, vy = m00 * ry + m01 * vy + m02 * ay, m10 * ry + m11 * vy + m12 * ay
        rz, vz = m00 * rz + m01 * vz + m02 * az, m10 * rz + m11 * vz + m12 * az
        knot_r[k + 1] = (rx, ry, rz)
        knot_v[k + 1] = (vx, vy, vz)
    return knot_r, knot_v


@dataclass(frozen=True)
class _Measured:
    """What a check measured of one trajectory, before it is judged against the limits."""

    thrust: np.ndarray  # (m, 3) thrust |u| the flight needs, N/kg
    velocities: np.ndarray  # (m, 3) the velocities the bounds are checked on
    wp_error: float  # m, worst waypoint miss
    wp_speeds: np.ndarray  # (n_waypoints,) speed at each waypoint
    end_error: float  # m/s, end velocity off the problem's
    duration_s: float
    n_pieces: int


def _judge(
    problem: PlanningProblem,
    measured: _Measured,
    position_tol_m: float,
    before: list[str],
    after: list[str],
) -> VerificationReport:
    """The limits checked on ``measured``, and the report of them with the failures found
    ``before`` and ``after`` them (in that order)."""
    thrust, velocities = measured.thrust, measured.velocities
    empty = thrust.shape[0] == 0
    thrust_ratio = 0.0 if empty else float(np.max(np.linalg.norm(thrust, axis=1)) / problem.u_max)
    min_up = float("inf") if empty else float(np.min(-thrust[:, 2]))
    tilt = _tilt_deg(thrust, problem.u_max)
    failures = (
        before
        + _limits_failures(
            problem,
            wp_error=measured.wp_error,
            thrust_ratio=thrust_ratio,
            velocities=velocities,
            wp_speeds=measured.wp_speeds,
            end_error=measured.end_error,
            min_up=min_up,
            position_tol_m=position_tol_m,
            tilt_deg=tilt,
            tilt_excess=_tilt_excess(problem, thrust),
        )
        + after
    )
    horizontal, climb, descent = _speed_extremes(velocities)
    return VerificationReport(
        ok=not failures,
        failures=tuple(failures),
        n_pieces=measured.n_pieces,
        position_tol_m=position_tol_m,
        max_waypoint_error_m=measured.wp_error,
        max_thrust_ratio=thrust_ratio,
        max_axis_speed=float(np.max(np.abs(velocities))),
        max_horizontal_axis_speed=horizontal,
        max_climb_speed=climb,
        max_descent_speed=descent,
        max_waypoint_speed=float(np.max(measured.wp_speeds)),
        end_velocity_error=measured.end_error,
        min_thrust_up=min_up,
        duration_s=measured.duration_s,
        max_tilt_deg=tilt,
        max_horizontal_speed=_horizontal_speed(velocities),
        drag_per_s=problem.drag_per_s,
    )


def _unusable(failures: list[str], n_pieces: int, position_tol_m: float) -> VerificationReport:
    """The report of pieces that cannot be integrated at all: every measure NaN."""
    measures = {
        f.name: float("nan")
        for f in fields(VerificationReport)
        if f.name not in ("ok", "failures", "n_pieces", "position_tol_m", "drag_per_s")
    }
    return VerificationReport(
        ok=False,
        failures=tuple(failures),
        n_pieces=n_pieces,
        position_tol_m=position_tol_m,
        **measures,
    )


def verify(
    problem: PlanningProblem,
    trajectory: PiecewiseThrustTrajectory,
    *,
    position_tol_m: float = 0.01,
) -> VerificationReport:
    """Re-simulate ``trajectory``'s pieces from ``problem.r0, problem.v0`` and check all limits."""
    dt = np.asarray(trajectory.dt, dtype=float).reshape(-1)
    thrust = np.asarray(trajectory.thrust, dtype=float).reshape(-1, 3)
    n = int(dt.shape[0])
    index = tuple(int(i) for i in trajectory.waypoint_piece_index)
    failures = _shape_failures(problem, dt, thrust, index)
    if failures:
        return _unusable(failures, n, position_tol_m)
    failures = _model_failures(problem, trajectory)
    knot_r, knot_v = _integrate(problem, dt, thrust)
    wp_knots = np.asarray(index) + 1
    measured = _Measured(
        thrust=thrust,
        velocities=knot_v,
        wp_error=float(np.max(np.linalg.norm(knot_r[wp_knots] - problem.waypoints, axis=1))),
        wp_speeds=np.linalg.norm(knot_v[wp_knots], axis=1),
        end_error=float(np.linalg.norm(knot_v[-1] - problem.v_end)),
        duration_s=float(np.sum(dt)),
        n_pieces=n,
    )
    legs = leg_speed_failures(problem, knot_v, index)
    return _judge(problem, measured, position_tol_m, failures, legs)


def _sample_times(trajectory: SampledTrajectory, dt: float) -> np.ndarray:
    """Every ``dt`` and every waypoint time, ending just inside the end: from the end on,
    samples hold (acceleration 0, not u + g)."""
    duration = float(trajectory.duration)
    wp_times = np.asarray(trajectory.waypoint_times, dtype=float)
    n_samples = max(2, math.ceil(duration / dt) + 1)
    times = np.unique(np.concatenate([np.linspace(0.0, duration, n_samples), wp_times]))
    times = times[times < duration] if duration > 0.0 else times
    return np.append(times, max(duration - 1e-9, 0.0))


def verify_sampled(
    problem: PlanningProblem,
    trajectory: SampledTrajectory,
    *,
    dt: float = 0.005,
    position_tol_m: float = 0.01,
) -> VerificationReport:
    """Check a trajectory known only through ``sample(t)`` (e.g. the smoothed polynomials).

    The thrust it needs is ``|a - g|`` of the sampled kinematic acceleration; smoothing does
    not keep it within ``u_max``, and this report is where that shows. Speeds between samples
    are not bounded, so ``dt`` should be small against the trajectory's time scales.
    """
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError("dt must be a finite number > 0")
    duration = float(trajectory.duration)
    wp_times = np.asarray(trajectory.waypoint_times, dtype=float)
    failures: list[str] = []
    times = _sample_times(trajectory, dt)
    sample = trajectory.sample(times)
    start = trajectory.sample(0.0)
    if np.linalg.norm(start.position - problem.r0) > position_tol_m:
        failures.append("trajectory does not start at the problem's start position")
    if len(wp_times) != problem.n_waypoints:
        failures.append(f"{len(wp_times)} waypoint times for {problem.n_waypoints} waypoints")
        wp_error = float("nan")
        wp_speeds = np.full(problem.n_waypoints, np.nan)
    else:
        at_wp = trajectory.sample(np.minimum(wp_times, max(duration - 1e-12, 0.0)))
        wp_error = float(np.max(np.linalg.norm(at_wp.position - problem.waypoints, axis=1)))
        wp_speeds = np.linalg.norm(at_wp.velocity, axis=1)
    measured = _Measured(
        # sample()'s acceleration is the thrust acceleration u + g (drag included)
        thrust=sample.acceleration - problem.gravity,
        velocities=sample.velocity,
        wp_error=wp_error,
        wp_speeds=wp_speeds,
        end_error=float(np.linalg.norm(trajectory.sample(duration).velocity - problem.v_end)),
        duration_s=duration,
        n_pieces=int(times.size),
    )
    legs = sampled_leg_speed_failures(problem, times, sample.velocity, wp_times)
    return _judge(problem, measured, position_tol_m, failures, legs)
