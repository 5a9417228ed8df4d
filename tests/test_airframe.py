"""The airframe in the planner: drag, PX4's tilt cone and horizontal speed norm, per viewpoint
``v_blur``. The closed form against a numerical ODE, every solver on the same model, the
verifier catching what breaks it, and k = 0 being today's problem exactly."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from planner_cases import paper_grid_points
from scipy.integrate import solve_ivp

from onboard.planning.baselines import bang_singular_bang, conventional_survey
from onboard.planning.dynamics import piece_factors, propagate, rk4_transition
from onboard.planning.pipeline import plan
from onboard.planning.problem import ProblemError, make_problem
from onboard.planning.reference import limit_result
from onboard.planning.smoothing import smooth
from onboard.planning.socp import solve_socp
from onboard.planning.stopgo import stop_and_go
from onboard.planning.trajectory import PiecewiseThrustTrajectory
from onboard.planning.verify import verify, verify_sampled

SIH = {"drag_per_s": 1.0, "tilt_max_deg": 45.0, "v_max_horizontal": 12.0}
G = np.array([0.0, 0.0, 9.81])


def _ode_state(k: float, r0, v0, accel, t: float) -> tuple[np.ndarray, np.ndarray]:
    """The ODE r' = v, v' = a - k v integrated by scipy (tight tolerances)."""

    def rhs(_t, y):
        return np.concatenate([y[3:], accel - k * y[3:]])

    sol = solve_ivp(
        rhs, (0.0, t), np.concatenate([r0, v0]), rtol=1e-12, atol=1e-12, method="DOP853"
    )
    return sol.y[:3, -1], sol.y[3:, -1]


def _sih_grid(**extra):
    return make_problem(paper_grid_points(), u_max=16.0, v_max=12.0, **{**SIH, **extra})


@pytest.fixture(scope="module")
def sih_plan():
    problem = _sih_grid(v_blur=3.0, v_max_up=3.0, v_max_down=1.5)
    return problem, plan(problem)


# --- the closed form ---------------------------------------------------------------------


@pytest.mark.parametrize("k", [0.3, 1.0, 4.0])
@pytest.mark.parametrize("h", [1e-7, 2e-4, 0.05, 1.3, 12.0])
def test_closed_form_against_a_numerical_ode(k: float, h: float) -> None:
    r0, v0, a = np.array([1.0, -2.0, 3.0]), np.array([4.0, 0.5, -1.0]), np.array([2.0, -7.0, 9.81])
    e, p1, p2 = piece_factors(k, np.array([h]))
    r_ode, v_ode = _ode_state(k, r0, v0, a, h)
    assert np.allclose(r0 + p1 * v0 + p2 * a, r_ode, rtol=1e-9, atol=1e-12)
    assert np.allclose(e * v0 + p1 * a, v_ode, rtol=1e-9, atol=1e-12)


def test_k_zero_is_exactly_todays_equations_and_the_series_joins_the_closed_form() -> None:
    h = np.array([0.0, 1e-9, 0.3, 7.0, 120.0])
    e, p1, p2 = piece_factors(0.0, h)
    assert np.array_equal(e, np.ones(5)) and np.array_equal(p1, h)
    assert np.array_equal(p2, h * h / 2.0)
    # either side of the series threshold (k h = 1e-3) the factors agree to rounding
    below = piece_factors(1.0, np.array([1e-3 * (1 - 1e-12)]))
    above = piece_factors(1.0, np.array([1e-3 * (1 + 1e-12)]))
    for lo, hi in zip(below, above, strict=True):
        assert float(hi[0]) == pytest.approx(float(lo[0]), rel=1e-9)
    # the knot recursion with k = 0 is today's vectorised cumsum, bit for bit
    rng = np.random.default_rng(3)
    dt, acc = rng.uniform(0, 2, 40), rng.normal(0, 5, (40, 3))
    knot_r, knot_v = propagate(0.0, dt, np.zeros(3), np.ones(3), acc)
    v_old = np.ones(3) + np.concatenate([np.zeros((1, 3)), np.cumsum(acc * dt[:, None], axis=0)])
    assert np.array_equal(knot_v, v_old)
    step = v_old[:-1] * dt[:, None] + 0.5 * acc * dt[:, None] ** 2
    assert np.array_equal(knot_r, np.concatenate([np.zeros((1, 3)), np.cumsum(step, axis=0)]))


def test_casadi_evaluates_the_same_function() -> None:
    h = ca.SX.sym("h", 4)
    k = ca.SX.sym("k")
    f = ca.Function("f", [k, h], list(piece_factors(k, h, exp=ca.exp, where=ca.if_else)))
    values = np.array([0.0, 1e-6, 0.4, 9.0])
    for drag in (0.0, 1.0):
        expected = piece_factors(drag, values)
        got = f(drag, values)
        for a, b in zip(got, expected, strict=True):
            assert np.allclose(np.asarray(a).ravel(), b, rtol=1e-13, atol=1e-15)


def test_trajectory_sample_is_the_ode_and_acceleration_is_thrust_plus_gravity() -> None:
    thrust = np.array([[3.0, 1.0, -11.0], [-2.0, 4.0, -9.0], [0.0, 0.0, -9.81]])
    traj = PiecewiseThrustTrajectory(
        np.zeros(3), np.array([1.0, 0.0, 0.0]), [1.5, 0.7, 2.0], thrust, (2,), drag_per_s=1.0
    )
    t = 1.9  # inside the second piece
    r_mid, v_mid = _ode_state(1.0, np.zeros(3), np.array([1.0, 0, 0]), thrust[0] + G, 1.5)
    r_ode, v_ode = _ode_state(1.0, r_mid, v_mid, thrust[1] + G, t - 1.5)
    s = traj.sample(t)
    assert np.allclose(s.position, r_ode, atol=1e-9) and np.allclose(s.velocity, v_ode, atol=1e-9)
    # the setpoint acceleration is u + g = v' + k v: what PX4 needs to produce the thrust
    assert np.allclose(s.acceleration, thrust[1] + G)
    kinematic = thrust[1] + G - 1.0 * s.velocity
    eps = 1e-6
    numeric = (traj.sample(t + eps).velocity - traj.sample(t - eps).velocity) / (2 * eps)
    assert np.allclose(numeric, kinematic, atol=1e-6)


def test_rk4_maps_are_independent_yet_agree_with_the_closed_form() -> None:
    h = np.array([0.01, 0.8, 25.0])
    maps = rk4_transition(1.0, h)
    e, p1, p2 = piece_factors(1.0, h)
    assert np.allclose(maps[:, 0, 1], p1, rtol=1e-10) and np.allclose(maps[:, 1, 1], e, rtol=1e-10)
    assert np.allclose(maps[:, 0, 2], p2, rtol=1e-10) and np.allclose(maps[:, 1, 2], p1, rtol=1e-10)


def test_velocity_between_knots_stays_on_the_segment_between_them() -> None:
    # the reason the verifier may check speed bounds at the knots only
    v0 = np.array([8.0, -3.0, 0.5])
    traj = PiecewiseThrustTrajectory(
        np.zeros(3), v0, [3.0], [[-9.0, 9.0, -12.0]], (0,), drag_per_s=1.0
    )
    v1 = traj.knot_velocities[-1]
    samples = traj.sample(np.linspace(0.0, 3.0 - 1e-9, 400)).velocity
    d = v1 - v0
    along = (samples - v0) @ d / (d @ d)
    assert np.all(along >= -1e-12) and np.all(along <= 1 + 1e-12)
    assert np.allclose(v0 + along[:, None] * d, samples, atol=1e-9)


# --- the problem ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"drag_per_s": -0.1}, "drag_per_s"),
        ({"drag_per_s": math.nan}, "drag_per_s"),
        ({"tilt_max_deg": 90.0}, "tilt_max_deg"),
        ({"tilt_max_deg": 0.0}, "tilt_max_deg"),
        ({"tilt_max_deg": 50.0, "u_max": 14.0}, "tilt_max_deg"),  # 14 cos 50 = 9.0 < g
        ({"v_max_horizontal": 0.0}, "v_max_horizontal"),
        ({"v_blur": [3.0] * 11}, "v_blur"),
        ({"v_blur": [3.0] * 5 + [0.0] + [3.0] * 6}, "v_blur[5]"),
        ({"v_max_horizontal": 5.0, "start_velocity": [4.0, 4.0, 0.0]}, "start.velocity_ned"),
    ],
)
def test_out_of_range_airframe_fields_name_the_field(kwargs, field) -> None:
    args = {"u_max": 16.0, "v_max": 12.0, **kwargs}
    with pytest.raises(ProblemError) as info:
        make_problem(paper_grid_points(), **args)
    assert info.value.field == field


def test_per_waypoint_v_blur_merges_to_the_tighter_bound() -> None:
    points = np.vstack([paper_grid_points()[:3], paper_grid_points()[2:3], paper_grid_points()[3:]])
    blur = [4.0] * 13
    blur[3] = 1.5  # the duplicate of waypoint 2
    problem = make_problem(points, u_max=16.0, v_max=12.0, v_blur=blur)
    assert problem.n_waypoints == 12
    assert problem.waypoint_v_blur[2] == 1.5 and problem.waypoint_v_blur[3] == 4.0


# --- every solver on the model --------------------------------------------------------------


def test_the_plan_flies_the_airframe_and_matches_the_limit_solver(sih_plan) -> None:
    problem, result = sih_plan
    assert result.method == "nlp-ball" and result.status == "optimal"
    report = result.verification
    assert report.ok and report.drag_per_s == 1.0
    assert report.max_tilt_deg <= 45.0 + 1e-4
    assert report.max_horizontal_speed <= 12.0 * (1 + 1e-6)
    assert report.max_waypoint_speed <= 3.0 * (1 + 1e-6)
    limit = limit_result(problem, result.trajectory)
    assert verify(problem, limit.trajectory).ok
    assert result.duration_s <= 1.01 * limit.trajectory.duration
    # and the airframe costs time: the same grid without drag and cone is faster
    free = make_problem(
        paper_grid_points(), u_max=16.0, v_max=12.0, v_blur=3.0, v_max_up=3.0, v_max_down=1.5
    )
    assert plan(free).duration_s < result.duration_s


def test_tilt_cone_binds_and_holds() -> None:
    problem = make_problem(paper_grid_points(), u_max=20.0, v_max=12.0, tilt_max_deg=30.0)
    result = plan(problem)
    assert result.verification.ok
    # without the cone the plan tilts far beyond 30 deg at 20 N/kg
    assert 29.9 <= result.verification.max_tilt_deg <= 30.0 + 1e-4
    free = plan(make_problem(paper_grid_points(), u_max=20.0, v_max=12.0))
    assert free.verification.max_tilt_deg > 45.0


def test_horizontal_norm_binds_on_a_diagonal_where_the_box_would_not() -> None:
    points = [[0.0, 0.0, -20.0], [200.0, 200.0, -20.0], [200.0, 0.0, -20.0]]
    boxed = plan(make_problem(points, u_max=16.0, v_max=10.0))
    assert boxed.verification.max_horizontal_speed > 13.5  # 10 per axis is 14.1 on a diagonal
    normed = make_problem(points, u_max=16.0, v_max=10.0, v_max_horizontal=12.0)
    result = plan(normed)
    assert result.verification.ok
    assert 11.9 <= result.verification.max_horizontal_speed <= 12.0 * (1 + 1e-6)


def test_socp_stop_and_go_and_baselines_verify_with_drag() -> None:
    problem = _sih_grid(v_blur=3.0)
    socp = plan(problem, method="socp")
    assert socp.method == "socp" and socp.verification.ok
    assert "scaled+fixed" in " ".join(socp.notes)
    sg = stop_and_go(problem)
    assert verify(problem, sg).ok and sg.drag_per_s == 1.0
    assert verify(problem, bang_singular_bang(problem)).ok
    assert verify(problem, conventional_survey(problem).trajectory).ok
    # a moving start takes the SOCP's bisection, exact at each scale
    moving = _sih_grid(start_velocity=[2.0, 0.0, 0.0])
    result = solve_socp(moving)
    assert result.mode == "bisection"


def test_per_waypoint_v_blur_is_honoured_by_every_solver() -> None:
    blur = [4.0] * 12
    blur[4] = 1.0
    problem = _sih_grid(v_blur=blur)
    result = plan(problem)
    assert result.verification.ok
    speeds = np.linalg.norm(result.trajectory.waypoint_velocities, axis=1)
    assert speeds[4] <= 1.0 * (1 + 1e-6)
    assert np.max(speeds) > 2.0  # the other viewpoints keep their looser bound
    bsb = bang_singular_bang(problem)
    assert verify(problem, bsb).ok
    assert np.linalg.norm(bsb.waypoint_velocities[4]) <= 1.0 * (1 + 1e-6)
    assert verify(problem, stop_and_go(problem)).ok
    # the verifier holds each viewpoint to its own bound
    looser = make_problem(problem.waypoints, u_max=16.0, v_max=12.0, v_blur=2.0, **SIH)
    failures = verify(looser, result.trajectory).failures
    assert failures and all("exceeds v_blur = 2" in f for f in failures)


def test_the_verifier_catches_a_plan_for_the_wrong_airframe(sih_plan) -> None:
    problem, result = sih_plan
    traj = result.trajectory
    # the same thrusts integrated without drag miss the waypoints by metres
    drag_free = PiecewiseThrustTrajectory(
        traj.start_position,
        traj.start_velocity,
        traj.dt,
        traj.thrust,
        traj.waypoint_piece_index,
        traj.gravity,
    )
    no_drag_problem = _sih_grid(v_blur=3.0, v_max_up=3.0, v_max_down=1.5, drag_per_s=0.0)
    failures = verify(no_drag_problem, drag_free).failures
    assert any("waypoint missed" in f for f in failures)
    assert any("integrates drag" in f for f in verify(problem, drag_free).failures)
    # a tighter cone than the plan flew is caught
    tight = _sih_grid(v_blur=3.0, v_max_up=3.0, v_max_down=1.5, tilt_max_deg=30.0)
    assert any("tilt" in f for f in verify(tight, traj).failures)


def test_smoothing_reports_thrust_with_drag(sih_plan) -> None:
    problem, result = sih_plan
    smoothed = smooth(result.trajectory)
    assert smoothed.drag_per_s == 1.0
    t = 0.37 * smoothed.duration
    eps = 1e-5
    s = smoothed.sample(t)
    numeric = (smoothed.sample(t + eps).velocity - smoothed.sample(t - eps).velocity) / (2 * eps)
    assert np.allclose(s.acceleration, numeric + 1.0 * s.velocity, atol=1e-4)
    report = verify_sampled(problem, smoothed)
    assert report.max_waypoint_error_m < 0.01 and report.max_tilt_deg > 0.0
