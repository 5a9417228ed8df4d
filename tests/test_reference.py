"""The limit solver: an exact refinement of its warm start, never slower, always verified."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.planning.baselines import bang_singular_bang
from onboard.planning.pipeline import plan
from onboard.planning.problem import make_problem
from onboard.planning.reference import (
    ReferenceSolveError,
    limit_result,
    refine_guess,
)
from onboard.planning.trajectory import PiecewiseThrustTrajectory
from onboard.planning.verify import verify


def paper_grid() -> np.ndarray:
    points = []
    for lane, x in enumerate((0.0, 10.0, 20.0, 30.0)):
        ys = [0.0, 10.0, 20.0] if lane % 2 == 0 else [20.0, 10.0, 0.0]
        points += [[x, y, -10.0] for y in ys]
    return np.asarray(points)


@pytest.fixture(scope="module")
def grid_problem():
    return make_problem(paper_grid(), u_max=12.0, v_max=10.0)


@pytest.fixture(scope="module")
def grid_plan(grid_problem):
    return plan(grid_problem, method="nlp")


def test_refined_guess_flies_exactly_the_warm_trajectory(grid_problem) -> None:
    warm = bang_singular_bang(grid_problem)
    guess = refine_guess(warm, 16)
    assert guess.dt.shape == (16 * 11,)
    assert guess.waypoint_piece_index == (-1, *[16 * (leg + 1) - 1 for leg in range(11)])
    refined = PiecewiseThrustTrajectory(
        start_position=warm.start_position,
        start_velocity=warm.start_velocity,
        dt=guess.dt,
        thrust=guess.thrust,
        waypoint_piece_index=guess.waypoint_piece_index,
    )
    assert refined.duration == pytest.approx(warm.duration, rel=1e-12)
    np.testing.assert_allclose(refined.waypoint_times, warm.waypoint_times, atol=1e-9)
    np.testing.assert_allclose(refined.knot_positions, guess.knot_positions, atol=1e-9)
    np.testing.assert_allclose(refined.knot_velocities, guess.knot_velocities, atol=1e-9)
    times = np.linspace(0.0, warm.duration, 301)
    np.testing.assert_allclose(
        refined.sample(times).position, warm.sample(times).position, atol=1e-9
    )


def test_limit_is_no_slower_than_the_planner_and_verifies(grid_problem, grid_plan) -> None:
    result = limit_result(grid_problem, grid_plan.trajectory)
    limit = result.trajectory
    assert result.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    report = verify(grid_problem, limit)
    assert report.ok, report.failures
    assert report.max_waypoint_error_m < 1e-6
    assert limit.n_pieces == 16 * 11
    assert limit.duration <= grid_plan.duration_s * (1.0 + 1e-6)
    # the planner is close to the limit; the paper's own NLP took 16.3 s here
    assert limit.duration > 0.98 * grid_plan.duration_s


def test_limit_beats_the_thrust_box_it_contains(grid_problem) -> None:
    bsb = bang_singular_bang(grid_problem)
    limit = limit_result(grid_problem, bsb).trajectory
    assert verify(grid_problem, limit).ok
    # the ball holds the box: strictly faster (the paper: about 8 %)
    assert limit.duration < 0.97 * bsb.duration


def test_limit_keeps_v_blur_and_min_thrust_from_a_moving_start() -> None:
    problem = make_problem(
        paper_grid()[:6],
        u_max=12.0,
        v_max=10.0,
        v_blur=4.0,
        start_position=[-10.0, 0.0, -10.0],
        start_velocity=[3.0, 0.0, 0.0],
        min_thrust_up=2.0,
    )
    warm = plan(problem, method="nlp").trajectory
    limit = limit_result(problem, warm).trajectory
    report = verify(problem, limit)
    assert report.ok, report.failures
    assert report.max_waypoint_speed <= 4.0 * (1 + 1e-6)
    assert report.min_thrust_up >= 2.0 * (1 - 1e-6)
    assert limit.duration <= warm.duration * (1.0 + 1e-6)
    assert limit.waypoint_piece_index[0] == 15  # the first leg, from the start, is refined too


def test_limit_refuses_a_warm_start_from_another_problem(grid_problem, grid_plan) -> None:
    other = make_problem(paper_grid()[:6], u_max=12.0, v_max=10.0)
    with pytest.raises(ValueError, match=r"warm\.waypoint_piece_index"):
        limit_result(other, grid_plan.trajectory)
    moved = make_problem(paper_grid(), u_max=12.0, v_max=10.0, start_velocity=[1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"warm\.start_velocity"):
        limit_result(moved, grid_plan.trajectory)
    with pytest.raises(ValueError, match="pieces_per_leg"):
        limit_result(grid_problem, grid_plan.trajectory, pieces_per_leg=8)


def test_an_ipopt_failure_is_an_error_not_a_trajectory(grid_problem, grid_plan) -> None:
    with pytest.raises(ReferenceSolveError, match="Maximum_Iterations_Exceeded") as info:
        limit_result(grid_problem, grid_plan.trajectory, max_iter=2)
    assert info.value.iterations == 2


def test_the_split_regulariser_costs_next_to_no_time(grid_problem) -> None:
    # From the bang-singular-bang warm start most of the 16 pieces of a leg share their
    # thrust, the flat directions the regulariser removes (measured 536 -> 358 iterations).
    warm = bang_singular_bang(grid_problem)
    exact = limit_result(grid_problem, warm, split_regularisation=0.0)
    regularised = limit_result(grid_problem, warm)
    assert verify(grid_problem, exact.trajectory).ok
    assert regularised.trajectory.duration == pytest.approx(exact.trajectory.duration, rel=1e-4)
    # the point of it: an even split converges in fewer iterations
    assert regularised.iterations < exact.iterations


def test_the_best_limit_owes_nothing_to_the_planner() -> None:
    """Independent starts: without the planner's plan it still finds a verified limit, and
    with it never a slower one than the refinement of that plan alone."""
    from onboard.planning.reference import best_limit

    points = [[0.0, 0.0, -30.0], [19.3, 5.2, -30.0], [38.6, 0.0, -30.0], [57.9, 5.2, -30.0]]
    problem = make_problem(points, u_max=14.0, v_max=10.0, v_blur=2.0)
    ours = plan(problem)
    own = limit_result(problem, ours.trajectory).trajectory
    start, best = best_limit(problem, ours.trajectory)
    assert start in ("planner", "stop-and-go", "bang-singular-bang")
    assert verify(problem, best.trajectory).ok
    assert best.trajectory.duration <= own.duration
    alone, independent = best_limit(problem, None)
    assert alone in ("stop-and-go", "bang-singular-bang")
    assert verify(problem, independent.trajectory).ok
    assert independent.trajectory.duration <= ours.duration_s * (1.0 + 1e-6)
