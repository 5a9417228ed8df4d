"""The one-solve scaled SOCP finds the smallest feasible fixed-step scale, exactly."""

from __future__ import annotations

import numpy as np
import pytest
from planner_cases import lawnmower, paper_grid

from onboard.planning import socp as socp_module
from onboard.planning.legs import make_layout, piece_time_estimates
from onboard.planning.problem import make_problem
from onboard.planning.socp import SocpFailed, solve_socp


def _within_limits(problem, result):
    assert np.all(np.linalg.norm(result.thrust, axis=1) <= problem.u_max * (1 + 1e-6))
    assert np.all(np.abs(result.knot_velocities) <= problem.v_max * (1 + 1e-6))
    knots = list(result.layout.speed_bounded_knots)
    if problem.v_blur is not None:
        speeds = np.linalg.norm(result.knot_velocities[knots], axis=1)
        assert np.all(speeds <= problem.v_blur * (1 + 1e-6))


def _fixed_scale_feasible(problem, result, scale):
    layout = result.layout
    tau = piece_time_estimates(problem, layout)
    status, _ = socp_module._solve(socp_module._build(problem, layout, tau, scale), None)
    return status in {"Solved", "AlmostSolved"}


def test_one_solve_on_the_paper_grid_respects_every_bound():
    problem = paper_grid()
    result = solve_socp(problem)
    assert result.mode == "scaled" and result.solves == 1
    assert result.dt.shape == (11 * 4,)
    _within_limits(problem, result)
    # the knot velocities integrate from the thrusts (the dynamics are exact)
    acc = result.thrust + problem.gravity
    v = problem.v0 + np.cumsum(acc * result.dt[:, None], axis=0)
    assert np.allclose(v, result.knot_velocities[1:], atol=1e-5)


def test_the_scale_is_minimal():
    """2 % faster is infeasible with the same steps; 2 % slower is feasible."""
    problem = lawnmower(3, 4, 20.0, 25.0, u_max=13.0, v_max=8.0, v_blur=4.0)
    result = solve_socp(problem)
    assert not _fixed_scale_feasible(problem, result, 0.98 * result.scale)
    assert _fixed_scale_feasible(problem, result, 1.02 * result.scale)


def test_a_moving_start_uses_bisection_and_stays_feasible():
    problem = make_problem(
        [[0, 0, -10], [30, 0, -10], [30, 30, -15]],
        u_max=12.0,
        v_max=8.0,
        v_blur=5.0,
        start_position=[-10, 0, -10],
        start_velocity=[4.0, 1.0, 0.0],
    )
    result = solve_socp(problem)
    assert result.mode == "bisection" and result.solves > 2
    _within_limits(problem, result)
    assert np.allclose(result.knot_velocities[0], problem.v0, atol=1e-6)


def test_min_thrust_up_is_a_constraint():
    problem = make_problem([[0, 0, -10], [0, 0, 20]], u_max=12.0, v_max=10.0, min_thrust_up=6.0)
    result = solve_socp(problem)
    assert np.all(-result.thrust[:, 2] >= 6.0 - 1e-5)
    free = solve_socp(make_problem([[0, 0, -10], [0, 0, 20]], u_max=12.0, v_max=10.0))
    assert free.dt.sum() < result.dt.sum()  # diving faster than free fall needs no idle floor


def test_layout_when_the_start_is_off_the_first_waypoint():
    problem = make_problem(
        [[0, 0, -10], [10, 0, -10]],
        u_max=12.0,
        v_max=10.0,
        start_position=[0, -10, -10],
        switching_points=2,
    )
    layout = make_layout(problem)
    assert layout.n_legs == 2 and layout.pieces_per_leg == 3
    assert layout.waypoint_piece_index == (2, 5)
    result = solve_socp(problem)
    assert result.dt.shape == (6,)


def test_time_limit_is_honoured():
    with pytest.raises(SocpFailed, match="time limit"):
        solve_socp(
            lawnmower(2, 3, 10.0, 10.0, u_max=12.0, v_max=10.0, start_velocity=[1.0, 0.0, 0.0]),
            time_limit_s=1e-9,
        )


def test_with_drag_the_scale_is_the_fixed_point_and_the_knots_are_exact():
    """Drag makes the scaled program's coefficients depend on the scale; the result must be
    the exact fixed-scale solution, within 0.2 % of the smallest feasible scale."""
    from onboard.planning.dynamics import propagate

    problem = lawnmower(
        3,
        4,
        20.0,
        25.0,
        u_max=16.0,
        v_max=12.0,
        v_blur=4.0,
        drag_per_s=1.0,
        tilt_max_deg=45.0,
        v_max_horizontal=12.0,
    )
    result = solve_socp(problem)
    assert result.mode == "scaled+fixed" and result.solves <= 6
    assert not _fixed_scale_feasible(problem, result, 0.998 * result.scale)
    assert _fixed_scale_feasible(problem, result, result.scale)
    _, knot_v = propagate(1.0, result.dt, problem.r0, problem.v0, result.thrust + problem.gravity)
    assert np.allclose(knot_v, result.knot_velocities, atol=1e-5)
    u = result.thrust
    assert np.all(np.linalg.norm(u[:, :2], axis=1) <= -u[:, 2] * (1 + 1e-6))  # tan 45 = 1
    assert np.all(np.hypot(*result.knot_velocities[:, :2].T) <= 12.0 * (1 + 1e-6))
