"""The verifier re-simulates from the problem's start and catches every kind of violation."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from onboard.planning.pipeline import plan
from onboard.planning.problem import make_problem
from onboard.planning.smoothing import smooth, smooth_and_verify
from onboard.planning.stopgo import stop_and_go
from onboard.planning.trajectory import PiecewiseThrustTrajectory
from onboard.planning.verify import verify, verify_sampled

G = np.array([0.0, 0.0, 9.81])


def straight_problem(**kw):
    base = {"u_max": 12.0, "v_max": 12.0, "v_blur": None}
    base.update(kw)
    return make_problem([[0.0, 0.0, -10.0], [20.0, 0.0, -10.0]], **base)


def bang_bang(problem):
    """Level rest-to-rest 20 m north: accelerate then brake at the full horizontal thrust."""
    a = math.sqrt(problem.u_max**2 - 9.81**2)
    t = math.sqrt(20.0 / a)
    thrust = np.array([[a, 0.0, -9.81], [-a, 0.0, -9.81]])
    return PiecewiseThrustTrajectory(problem.r0, problem.v0, np.array([t, t]), thrust, (-1, 1))


def test_exact_bang_bang_passes_with_its_figures():
    problem = straight_problem()
    report = verify(problem, bang_bang(problem))
    assert report.ok, report.failures
    assert report.max_waypoint_error_m < 1e-9
    assert report.max_thrust_ratio == pytest.approx(1.0, abs=1e-12)
    a = math.sqrt(12.0**2 - 9.81**2)
    assert report.max_axis_speed == pytest.approx(math.sqrt(20.0 * a))
    assert report.to_json()["ok"] is True


def test_thrust_above_u_max_fails():
    problem = straight_problem()
    traj = bang_bang(problem)
    hot = PiecewiseThrustTrajectory(
        traj.start_position,
        traj.start_velocity,
        traj.dt,
        traj.thrust * 1.001,
        traj.waypoint_piece_index,
    )
    report = verify(problem, hot)
    assert not report.ok
    assert any("thrust" in f for f in report.failures)


def test_missed_waypoint_fails_beyond_one_centimetre():
    problem = straight_problem()
    traj = bang_bang(problem)
    short = PiecewiseThrustTrajectory(
        traj.start_position,
        traj.start_velocity,
        traj.dt * 0.999,
        traj.thrust,
        traj.waypoint_piece_index,
    )
    report = verify(problem, short)
    assert not report.ok and report.max_waypoint_error_m > 0.01
    assert any("waypoint missed" in f for f in report.failures)
    assert verify(problem, short, position_tol_m=0.1).max_waypoint_error_m < 0.1


def test_speed_limits_fail():
    traj = bang_bang(straight_problem())
    slow = straight_problem(v_max=10.0)
    assert any("v_max" in f for f in verify(slow, traj).failures)
    three = make_problem(
        [[0.0, 0.0, -10.0], [10.0, 0.0, -10.0], [20.0, 0.0, -10.0]],
        u_max=12.0,
        v_max=10.0,
        v_blur=2.0,
    )
    a = math.sqrt(12.0**2 - 9.81**2)
    t = math.sqrt(20.0 / a)
    tri = PiecewiseThrustTrajectory(
        three.r0, three.v0, np.array([t, t]), np.array([[a, 0, -9.81], [-a, 0, -9.81]]), (-1, 0, 1)
    )
    report = verify(three, tri)
    assert any("v_blur" in f for f in report.failures)
    assert report.max_waypoint_speed == pytest.approx(math.sqrt(20.0 * a))


def test_end_velocity_and_start_state_are_checked():
    problem = straight_problem(end_velocity=[1.0, 0.0, 0.0])
    assert any("end velocity" in f for f in verify(problem, bang_bang(straight_problem())).failures)
    moved = straight_problem(start_position=[0.0, 0.0, -10.0005])
    assert any("start position" in f for f in verify(moved, bang_bang(straight_problem())).failures)


def test_min_thrust_up_is_checked():
    with pytest.raises(Exception, match="min_thrust_up"):
        make_problem([[0, 0, 0], [1, 0, 0]], u_max=12.0, v_max=10.0, min_thrust_up=9.9)
    problem = straight_problem(min_thrust_up=5.0)
    ok = verify(problem, bang_bang(problem))
    assert ok.ok and ok.min_thrust_up == pytest.approx(9.81)
    traj = bang_bang(problem)
    weak = PiecewiseThrustTrajectory(
        traj.start_position,
        traj.start_velocity,
        traj.dt,
        traj.thrust * np.array([1.0, 1.0, 0.4]),
        (-1, 1),
    )
    assert any("min_thrust_up" in f for f in verify(problem, weak).failures)


def test_a_different_gravity_is_refused():
    """A trajectory integrated under another gravity would fly somewhere else."""
    problem = straight_problem()
    traj = bang_bang(problem)
    moon = PiecewiseThrustTrajectory(
        traj.start_position,
        traj.start_velocity,
        traj.dt,
        traj.thrust,
        traj.waypoint_piece_index,
        np.array([0.0, 0.0, 9.80]),
    )
    failures = verify(problem, moon).failures
    assert any("different gravity" in f for f in failures), failures
    assert verify(problem, traj).ok


def test_a_different_start_velocity_is_refused():
    problem = straight_problem()
    traj = bang_bang(problem)
    moving = PiecewiseThrustTrajectory(
        traj.start_position,
        np.array([0.0, 1e-5, 0.0]),
        traj.dt,
        traj.thrust,
        traj.waypoint_piece_index,
    )
    failures = verify(problem, moving).failures
    assert any("start velocity" in f for f in failures), failures


def test_negative_durations_and_piece_count_mismatches_are_refused():
    """The trajectory class refuses both at construction; the verifier does not rely on it."""
    problem = straight_problem()
    backwards = bang_bang(problem)
    object.__setattr__(backwards, "dt", np.array([-backwards.dt[0], backwards.dt[1]]))
    report = verify(problem, backwards)
    assert not report.ok and "negative piece duration" in report.failures
    assert math.isnan(report.duration_s)
    extra = bang_bang(problem)
    object.__setattr__(extra, "thrust", np.vstack([extra.thrust, [[0.0, 0.0, -9.81]]]))
    report = verify(problem, extra)
    assert not report.ok and "dt and thrust have different numbers of pieces" in report.failures


def test_it_does_not_trust_the_knot_arrays():
    """Forged knot states that hit the waypoints do not fool it: it re-integrates the pieces."""
    problem = straight_problem()
    traj = bang_bang(problem)
    wrong = PiecewiseThrustTrajectory(
        traj.start_position,
        traj.start_velocity,
        traj.dt * 0.9,
        traj.thrust,
        traj.waypoint_piece_index,
    )
    forged = traj.knot_positions.copy()
    object.__setattr__(wrong, "knot_positions", forged)
    assert np.allclose(wrong.waypoint_positions, problem.waypoints)
    assert not verify(problem, wrong).ok


def test_malformed_trajectories_are_refused():
    problem = straight_problem()
    traj = bang_bang(problem)
    nan = PiecewiseThrustTrajectory(
        traj.start_position, traj.start_velocity, np.array([np.nan, 1.0]), traj.thrust, (-1, 1)
    )
    assert any("non-finite" in f for f in verify(problem, nan).failures)
    backwards = PiecewiseThrustTrajectory(
        traj.start_position, traj.start_velocity, traj.dt, traj.thrust, (1, 1)
    )
    assert any("increase" in f for f in verify(problem, backwards).failures)
    short = PiecewiseThrustTrajectory(
        traj.start_position, traj.start_velocity, traj.dt, traj.thrust, (1,)
    )
    assert not verify(problem, short).ok


def test_stop_and_go_is_always_feasible_even_from_a_moving_start():
    problem = make_problem(
        [[0, 0, -10], [30, 5, -20], [30, -20, -5]],
        u_max=11.0,
        v_max=6.0,
        v_blur=1.0,
        start_position=[-5, 0, -10],
        start_velocity=[3.0, -2.0, 1.0],
        end_velocity=[0.5, 0.0, 0.0],
        min_thrust_up=2.0,
    )
    report = verify(problem, stop_and_go(problem))
    assert report.ok, report.failures


def test_verify_sampled_agrees_with_verify_on_pieces():
    problem = straight_problem()
    traj = bang_bang(problem)
    exact = verify(problem, traj)
    sampled = verify_sampled(problem, traj, dt=0.001)
    assert sampled.ok, sampled.failures
    assert sampled.max_thrust_ratio == pytest.approx(exact.max_thrust_ratio, rel=1e-9)
    assert sampled.max_axis_speed == pytest.approx(exact.max_axis_speed, rel=1e-3)


def test_smoothing_matches_waypoints_and_reports_the_thrust_it_needs():
    problem = make_problem(
        [[0, 0, -10], [20, 0, -10], [20, 20, -10], [0, 20, -10]], u_max=12.0, v_max=10.0
    )
    traj = stop_and_go(problem)
    smoothed = smooth(traj)
    at = smoothed.sample(traj.waypoint_times)
    assert np.allclose(at.position, problem.waypoints, atol=1e-9)
    assert np.allclose(at.velocity, traj.waypoint_velocities, atol=1e-9)
    mids = 0.5 * (smoothed.knot_times[:-1] + smoothed.knot_times[1:])
    assert np.allclose(smoothed.sample(mids).position, traj.sample(mids).position, atol=1e-9)
    _, report = smooth_and_verify(problem, traj)
    assert report.max_waypoint_error_m < 1e-6
    # a quartic through rest-to-rest bang-bang legs needs more peak thrust than u_max
    assert report.max_thrust_ratio > 1.0
    assert any("thrust" in f for f in report.failures)


def test_a_long_cruise_under_drag_is_integrated_not_overflowed():
    """A 100 m leg at 1 cm/s with drag 10/s: the cruise piece is 1e4 s, k h = 1e5. RK4 at
    4096 steps per piece is unstable there (k d = 24 > 2.79), overflowed to NaN, and every
    plan of such a problem, stop-and-go included, was refused: PlanningFailed for a
    valid problem."""
    problem = make_problem([[0, 0, -10], [100, 0, -10]], u_max=12.0, v_max=0.01, drag_per_s=10.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the overflow was a RuntimeWarning first
        report = verify(problem, stop_and_go(problem))
        assert report.ok, report.failures
        result = plan(problem)
    assert result.verification.ok and result.duration_s > 1e4
