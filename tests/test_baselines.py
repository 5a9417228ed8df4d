"""Bang-singular-bang and the conventional survey against hand arithmetic and the verifier."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.planning.baselines import (
    PX4_MPC_ACC_HOR_DEFAULT,
    acceleration_box,
    active_axes,
    bang_singular_bang,
    bang_singular_bang_result,
    conventional_survey,
    detect_lanes,
)
from onboard.planning.problem import make_problem
from onboard.planning.verify import verify

G = 9.81


def paper_grid() -> np.ndarray:
    """The seed paper's 30 m x 20 m grid: lanes at x = 0, 10, 20, 30, points y = 0, 10, 20."""
    points = []
    for lane, x in enumerate((0.0, 10.0, 20.0, 30.0)):
        ys = [0.0, 10.0, 20.0] if lane % 2 == 0 else [20.0, 10.0, 0.0]
        points += [[x, y, -10.0] for y in ys]
    return np.asarray(points)


# --- the acceleration box ---------------------------------------------------------------


def test_box_for_a_level_survey_is_the_square_in_the_level_thrust_disc() -> None:
    problem = make_problem(paper_grid(), u_max=12.0, v_max=10.0)
    assert active_axes(problem) == (True, True, False)
    half = acceleration_box(problem).half_width
    # 2 b^2 + g^2 = u_max^2: b = sqrt((144 - 96.2361) / 2) = sqrt(23.88195) = 4.886916
    assert half[0] == pytest.approx(4.886916, abs=1e-6)
    assert half[1] == pytest.approx(4.886916, abs=1e-6)
    assert half[2] == 0.0
    corner = np.array([half[0], half[1], 0.0]) - problem.gravity
    assert np.linalg.norm(corner) == pytest.approx(12.0, rel=1e-12)


def test_box_for_a_climbing_survey_keeps_every_corner_in_the_ball() -> None:
    problem = make_problem([[0, 0, 0], [10, 5, -8]], u_max=15.0, v_max=10.0)
    half = acceleration_box(problem).half_width
    b = half[0]
    assert half[1] == half[2] == b
    # worst corner: 2 b^2 + (b + g)^2 = u_max^2 -> 3 b^2 + 19.62 b + 96.2361 - 225 = 0
    assert b == pytest.approx((-19.62 + math.sqrt(19.62**2 + 12 * 128.7639)) / 6, rel=1e-9)
    assert np.linalg.norm(np.array([b, b, -b]) - problem.gravity) == pytest.approx(15.0)


# --- bang-singular-bang -----------------------------------------------------------------


def test_bang_singular_bang_1d_with_a_cruise_matches_the_closed_form() -> None:
    # Only x moves, so b = sqrt(u_max^2 - g^2) = sqrt(144 - 96.2361) = sqrt(47.7639)
    # = 6.911143. 20 m rest to rest: sqrt(b L) = 11.76 > v_max = 10, so accelerate, cruise,
    # brake: T = L / v + v / b = 2 + 10 / 6.911143 = 2 + 1.446939 = 3.446939 s.
    problem = make_problem([[0, 0, -10], [20, 0, -10]], u_max=12.0, v_max=10.0)
    result = bang_singular_bang_result(problem)
    assert result.status == "Solve_Succeeded"
    assert result.trajectory.duration == pytest.approx(3.446939, abs=2e-5)
    assert verify(problem, result.trajectory).ok


def test_bang_singular_bang_1d_bang_bang_matches_the_closed_form() -> None:
    # 5 m: sqrt(b L) = 5.88 < 10, bang-bang: T = 2 sqrt(L / b) = 2 sqrt(0.723469) = 1.701140 s
    problem = make_problem([[0, 0, -10], [0, 5, -10]], u_max=12.0, v_max=10.0)
    trajectory = bang_singular_bang(problem)
    assert trajectory.duration == pytest.approx(1.701140, abs=2e-5)
    assert verify(problem, trajectory).ok


def test_bang_singular_bang_on_the_paper_grid_is_the_papers_figure_and_verifies() -> None:
    problem = make_problem(paper_grid(), u_max=12.0, v_max=10.0)
    trajectory = bang_singular_bang(problem)
    report = verify(problem, trajectory)
    assert report.ok, report.failures
    assert trajectory.n_pieces == 4 * 11  # 3 switching points per leg
    # the paper reports 17.5 s for its bang-singular-bang solution; this one: 17.42 s
    assert 17.0 < trajectory.duration < 17.6
    half = acceleration_box(problem).half_width
    accel = trajectory.thrust + problem.gravity
    assert np.all(np.abs(accel) <= half + 1e-6)


def test_bang_singular_bang_respects_v_blur_and_a_moving_start() -> None:
    problem = make_problem(
        paper_grid(),
        u_max=12.0,
        v_max=10.0,
        v_blur=3.0,
        start_position=[-5.0, -5.0, -10.0],
        start_velocity=[2.0, 0.0, 0.0],
    )
    trajectory = bang_singular_bang(problem)
    report = verify(problem, trajectory)
    assert report.ok, report.failures
    assert report.max_waypoint_speed <= 3.0 * (1 + 1e-6)
    assert trajectory.waypoint_piece_index[0] == 3  # the first leg comes from the start


# --- conventional -----------------------------------------------------------------------


def one_lane():
    return make_problem(
        [[0, 0, -10], [0, 10, -10], [0, 20, -10]], u_max=12.0, v_max=10.0, v_blur=5.0
    )


def test_conventional_one_lane_at_px4_acceleration_matches_hand_arithmetic() -> None:
    problem = one_lane()
    survey = conventional_survey(problem, PX4_MPC_ACC_HOR_DEFAULT)
    # back 10 m to the turnaround point, rest to rest at 3 m/s^2 (peak sqrt(30) < 10):
    #   2 sqrt(10 / 3) = 3.651484 s
    # turnaround + lane + turnaround = 40 m at cruise min(5, 10) = 5 m/s:
    #   accelerate 5 / 3 = 1.666667 s over 25 / 6 = 4.166667 m, brake the same,
    #   cruise (40 - 8.333333) / 5 = 6.333333 s: 9.666667 s
    assert survey.duration == pytest.approx(3.651484 + 9.666667, abs=1e-5)
    assert survey.lanes == ((0, 2),)
    assert survey.cruise_speed == 5.0
    report = verify(problem, survey.trajectory)
    assert report.ok, report.failures
    # the whole lane is flown at cruise speed: the turnaround (10 m) exceeds 4.17 m
    assert np.allclose(np.linalg.norm(survey.trajectory.waypoint_velocities, axis=1), 5.0)
    assert survey.trajectory.knot_positions[-1] == pytest.approx([0.0, 30.0, -10.0])


def test_conventional_one_lane_at_full_level_thrust_matches_hand_arithmetic() -> None:
    survey = conventional_survey(one_lane())
    assert survey.a_max == pytest.approx(math.sqrt(144.0 - G * G), rel=1e-12)  # 6.911143
    # back 10 m, peak sqrt(69.11) = 8.31 < 10: 2 sqrt(10 / 6.911143) = 2 * 1.202888 = 2.405775 s
    # lane: ramps 2 * 5 / 6.911143 = 1.446939 s over 2 * 25 / (2 * 6.911143) = 3.617347 m,
    # cruise (40 - 3.617347) / 5 = 7.276531 s; total 2.405775 + 1.446939 + 7.276531
    assert survey.duration == pytest.approx(2.405775 + 1.446939 + 7.276531, abs=1e-5)
    report = verify(one_lane(), survey.trajectory)
    assert report.ok, report.failures
    assert report.max_thrust_ratio == pytest.approx(1.0, abs=1e-9)  # full thrust when ramping


def test_conventional_short_turnaround_enters_the_lane_slower_never_faster() -> None:
    problem = one_lane()
    survey = conventional_survey(problem, PX4_MPC_ACC_HOR_DEFAULT, turnaround_m=2.0)
    speeds = np.linalg.norm(survey.trajectory.waypoint_velocities, axis=1)
    # sqrt(2 * 3 * 2) = 3.4641 m/s at the first viewpoint; cruise 5 m/s in the middle
    assert speeds[0] == pytest.approx(math.sqrt(12.0), abs=1e-9)
    assert speeds[1] == pytest.approx(5.0)
    assert verify(problem, survey.trajectory).ok


def test_conventional_on_the_paper_grid_detects_lanes_and_verifies() -> None:
    problem = make_problem(paper_grid(), u_max=12.0, v_max=10.0)
    assert detect_lanes(problem.waypoints) == [(0, 2), (3, 5), (6, 8), (9, 11)]
    for a_max in (None, PX4_MPC_ACC_HOR_DEFAULT):
        survey = conventional_survey(problem, a_max)
        report = verify(problem, survey.trajectory)
        assert report.ok, report.failures
        assert survey.duration > bang_singular_bang(problem).duration


def test_conventional_visits_stray_viewpoints_stop_to_stop() -> None:
    # a lane, then a viewpoint off every lane direction
    problem = make_problem(
        [[0, 0, -10], [0, 10, -10], [0, 20, -10], [15, 35, -10]], u_max=12.0, v_max=10.0, v_blur=5.0
    )
    survey = conventional_survey(problem, 3.0)
    assert survey.lanes == ((0, 2),)
    report = verify(problem, survey.trajectory)
    assert report.ok, report.failures
    assert np.linalg.norm(survey.trajectory.waypoint_velocities[3]) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"a_max": 0.0}, "a_max"),
        ({"a_max": float("nan")}, "a_max"),
        ({"turnaround_m": -1.0}, "turnaround_m"),
        ({"lanes": [(2, 1)]}, "lanes"),
    ],
)
def test_conventional_refuses_bad_input_naming_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        conventional_survey(one_lane(), **kwargs)


def test_lanes_meeting_head_on_share_no_viewpoint() -> None:
    points = [[0, 0, -10], [0, 10, -10], [0, 20, -10], [0, 10, -10], [0, 0, -10]]
    assert detect_lanes(np.asarray(points, dtype=float)) == [(0, 2), (3, 4)]
    problem = make_problem(points, u_max=12.0, v_max=10.0, v_blur=5.0)
    survey = conventional_survey(problem, 3.0)
    report = verify(problem, survey.trajectory)
    assert report.ok, report.failures


def test_conventional_refuses_overlapping_lanes() -> None:
    problem = make_problem(paper_grid(), u_max=12.0, v_max=10.0)
    with pytest.raises(ValueError, match="lanes: \\(2, 5\\) overlaps"):
        conventional_survey(problem, lanes=[(0, 2), (2, 5)])


def test_conventional_refuses_a_crooked_lane_and_a_moving_end() -> None:
    problem = make_problem(paper_grid(), u_max=12.0, v_max=10.0)
    with pytest.raises(ValueError, match="lanes: \\(1, 3\\) is not a straight run"):
        conventional_survey(problem, lanes=[(1, 3)])
    moving_end = make_problem(paper_grid(), u_max=12.0, v_max=10.0, end_velocity=[0, 1, 0])
    with pytest.raises(ValueError, match="end_velocity_ned"):
        conventional_survey(moving_end)
