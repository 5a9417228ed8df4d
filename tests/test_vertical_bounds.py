"""Vertical speed bounds: PX4's MPC_Z_VEL_MAX_UP / _DN as an asymmetric velocity box.

NED: down is +, so climbing is ``v_d < 0`` (bounded by ``v_max_up``) and descending
``v_d > 0`` (bounded by ``v_max_down``). Every solver must keep the box and the verifier
must refuse a trajectory that leaves it.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from onboard.cli import main
from onboard.planning.baselines import bang_singular_bang, conventional_survey
from onboard.planning.pipeline import plan
from onboard.planning.planfile import problem_from_json, problem_to_json
from onboard.planning.problem import ProblemError, make_problem
from onboard.planning.reference import limit_result
from onboard.planning.stopgo import stop_and_go
from onboard.planning.trajectory import PiecewiseThrustTrajectory
from onboard.planning.verify import verify, verify_sampled
from onboard.survey.camera import Camera
from onboard.survey.coverage import area_polygon, survey_grid

UP, DOWN = 3.0, 1.5  # PX4 v1.16 defaults, m/s
G = np.array([0.0, 0.0, 9.81])

# climb 50 m, cross 30 m, descend 40 m: both vertical bounds must bind
CLIMB_DESCENT = [[0.0, 0.0, -10.0], [0.0, 0.0, -60.0], [30.0, 0.0, -60.0], [30.0, 0.0, -20.0]]


def climb_descent(**kw):
    base = {"u_max": 13.0, "v_max": 10.0, "v_blur": 4.0, "v_max_up": UP, "v_max_down": DOWN}
    base.update(kw)
    return make_problem(CLIMB_DESCENT, **base)


def test_defaults_are_v_max_and_explicit_equal_bounds_change_nothing():
    free = climb_descent(v_max_up=None, v_max_down=None)
    assert free.v_up == free.v_down == 10.0
    assert free.v_max_up is None and free.v_max_down is None
    np.testing.assert_array_equal(free.velocity_lower, [-10.0, -10.0, -10.0])
    same = climb_descent(v_max_up=10.0, v_max_down=10.0)
    a, b = plan(free), plan(same)
    assert a.verification.ok and b.verification.ok
    assert a.duration_s == pytest.approx(b.duration_s, rel=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"v_max_up": 0.0}, "v_max_up"),
        ({"v_max_down": -1.5}, "v_max_down"),
        ({"v_max_down": float("nan")}, "v_max_down"),
        ({"v_max_up": "3"}, "v_max_up"),
        ({"start_velocity": [0.0, 0.0, 2.0]}, "start.velocity_ned"),  # descending at 2 > 1.5
        ({"end_velocity": [0.0, 0.0, -3.5]}, "end_velocity_ned"),  # climbing at 3.5 > 3
    ],
)
def test_bad_vertical_bounds_name_the_field(kwargs, field):
    with pytest.raises(ProblemError) as info:
        climb_descent(**kwargs)
    assert info.value.field == field


def test_climb_and_descent_bind_and_every_solver_keeps_them():
    problem = climb_descent()
    result = plan(problem)
    report = result.verification
    assert result.method.startswith("nlp") and report.ok, report.failures
    # the bounds bind: the plan climbs and descends at (almost) the full allowed rate ...
    assert UP * (1 - 1e-3) <= report.max_climb_speed <= UP * (1 + 1e-6)
    assert DOWN * (1 - 1e-3) <= report.max_descent_speed <= DOWN * (1 + 1e-6)
    # ... and no faster: 50 m up at <= 3 m/s and 40 m down at <= 1.5 m/s take at least
    assert result.duration_s > 50.0 / UP + 40.0 / DOWN
    unbounded = plan(climb_descent(v_max_up=None, v_max_down=None))
    assert unbounded.verification.max_descent_speed > 3.0 * DOWN
    assert result.duration_s > unbounded.duration_s + 20.0
    # the other solvers: SOCP, stop-and-go, both baselines, the limit
    others = {
        "socp": plan(problem, method="socp").trajectory,
        "stop-and-go": stop_and_go(problem),
        "bsb": bang_singular_bang(problem),
        "conventional": conventional_survey(problem).trajectory,
        "limit": limit_result(problem, result.trajectory).trajectory,
    }
    for name, trajectory in others.items():
        check = verify(problem, trajectory)
        assert check.ok, (name, check.failures)
        assert check.max_descent_speed <= DOWN * (1 + 1e-6), name
        assert check.max_climb_speed <= UP * (1 + 1e-6), name


def _paper_area(**limits):
    """The paper's 350 m x 600 m survey at 120 m, 50 % overlap (21 viewpoints)."""
    camera = Camera.from_fov(
        "paper 87x71", hfov_deg=87.0, vfov_deg=71.0, image_width_px=4000, image_height_px=3000
    )
    area = area_polygon([(0.0, 0.0), (600.0, 0.0), (600.0, 350.0), (0.0, 350.0)])
    grid = survey_grid(area, camera, altitude_m=120.0, overlap_front=0.5, overlap_side=0.5)
    return make_problem(grid.viewpoints, u_max=14.0, v_max=10.0, v_blur=5.0, **limits)


def _depth_per_leg(trajectory, altitude_d):
    """Deepest point below the survey altitude (m, down +) on each leg, and the leg times."""
    times = trajectory.waypoint_times
    depths = []
    for t0, t1 in itertools.pairwise(times):
        z = trajectory.sample(np.linspace(t0, t1, 4001)).position[:, 2]
        depths.append(float(np.max(z)) - altitude_d)
    return np.array(depths), np.diff(times)


def test_the_survey_no_longer_dives_to_borrow_thrust():
    """With only |u| <= u_max the plan dives ~13 m between viewpoints; v_max_down caps it.

    Each leg starts and ends on the survey altitude, descends no faster than v_max_down and
    climbs back no faster than v_max_up, so a leg of duration T can go at most
    ``d = T v_up v_down / (v_up + v_down)`` below it (down for d / v_down, up for d / v_up).
    """
    free = plan(_paper_area())
    bounded_problem = _paper_area(v_max_up=UP, v_max_down=DOWN)
    bounded = plan(bounded_problem)
    assert free.verification.ok and bounded.verification.ok
    altitude_d = float(bounded_problem.waypoints[0, 2])
    assert np.all(bounded_problem.waypoints[:, 2] == altitude_d)
    free_depth, _ = _depth_per_leg(free.trajectory, altitude_d)
    depth, leg_time = _depth_per_leg(bounded.trajectory, altitude_d)
    bound = leg_time * UP * DOWN / (UP + DOWN)
    assert np.all(depth <= bound + 1e-6), (depth - bound).max()
    assert free_depth.max() > 10.0  # the unbounded optimiser really does dive (13.2 m)
    assert depth.max() < 0.6 * free_depth.max()  # measured 7.1 m against 13.2 m
    assert bounded.verification.max_descent_speed <= DOWN * (1 + 1e-6)
    # the price in survey time is small: measured +0.23 %
    assert bounded.duration_s < 1.01 * free.duration_s


def test_verifier_catches_a_descent_faster_than_v_max_down():
    """Straight down 20 m, rest to rest at 2 m/s^2: peaks at sqrt(2 * 2 * 10) = 6.3 m/s."""
    problem = make_problem(
        [[0.0, 0.0, -30.0], [0.0, 0.0, -10.0]], u_max=13.0, v_max=10.0, v_max_down=DOWN
    )
    a = 2.0
    t = math.sqrt(2.0 * 10.0 / a)  # 10 m each half
    thrust = np.array([[0.0, 0.0, a - 9.81], [0.0, 0.0, -a - 9.81]])
    dive = PiecewiseThrustTrajectory(problem.r0, problem.v0, np.array([t, t]), thrust, (-1, 1))
    report = verify(problem, dive)
    assert not report.ok and report.max_waypoint_error_m < 1e-9  # only the descent is wrong
    assert len(report.failures) == 1
    assert "descent speed" in report.failures[0] and "v_max_down = 1.5" in report.failures[0]
    assert report.max_descent_speed == pytest.approx(math.sqrt(2 * a * 10.0))
    assert report.max_climb_speed == pytest.approx(0.0, abs=1e-12)
    sampled = verify_sampled(problem, dive, dt=0.001)
    assert any("descent speed" in f for f in sampled.failures)
    # the same dive is fine without the bound, and a climb is checked against v_max_up
    relaxed = make_problem([[0.0, 0.0, -30.0], [0.0, 0.0, -10.0]], u_max=13.0, v_max=10.0)
    assert verify(relaxed, dive).ok
    climb = make_problem(
        [[0.0, 0.0, -10.0], [0.0, 0.0, -30.0]], u_max=13.0, v_max=10.0, v_max_up=UP
    )
    up = PiecewiseThrustTrajectory(
        climb.r0,
        climb.v0,
        np.array([t, t]),
        np.array([[0.0, 0.0, -a - 9.81], [0.0, 0.0, a - 9.81]]),
        (-1, 1),
    )
    assert any("climb speed" in f and "v_max_up = 3" in f for f in verify(climb, up).failures)


def test_problem_json_round_trip_and_plan_json_echo(tmp_path):
    doc = {
        "waypoints_ned": CLIMB_DESCENT,
        "u_max": 13.0,
        "v_max": 10.0,
        "v_blur": 4.0,
        "v_max_up": UP,
        "v_max_down": DOWN,
    }
    problem = problem_from_json(doc)
    assert (problem.v_max_up, problem.v_max_down) == (UP, DOWN)
    again = problem_from_json(problem_to_json(problem))
    assert (again.v_up, again.v_down) == (UP, DOWN)
    assert problem_from_json({**doc, "v_max_up": None}).v_up == 10.0  # null: v_max
    path = tmp_path / "problem.json"
    path.write_text(json.dumps(doc))
    out = tmp_path / "plan.json"
    assert main(["plan", str(path), "--out", str(out)]) == 0
    plan_doc = json.loads(out.read_text())
    assert plan_doc["problem"]["v_max_up"] == UP and plan_doc["problem"]["v_max_down"] == DOWN
    assert plan_doc["verification"]["ok"] is True
    assert plan_doc["verification"]["max_descent_speed"] <= DOWN * (1 + 1e-6)
    default = json.loads(json.dumps({k: v for k, v in doc.items() if not k.startswith("v_max_")}))
    assert problem_to_json(problem_from_json(default))["v_max_down"] is None


@pytest.mark.parametrize(("value", "message"), [(0, "must be > 0"), ("fast", "must be a number")])
def test_cli_refuses_bad_vertical_bounds(tmp_path, capsys, value, message):
    path = tmp_path / "problem.json"
    path.write_text(
        json.dumps(
            {"waypoints_ned": CLIMB_DESCENT, "u_max": 13.0, "v_max": 10.0, "v_max_down": value}
        )
    )
    out = tmp_path / "plan.json"
    assert main(["plan", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error: v_max_down:" in err[0] and message in err[0]
    assert not out.exists()


def test_cli_help_documents_the_vertical_bounds(capsys):
    with pytest.raises(SystemExit):
        main(["plan", "--help"])
    text = capsys.readouterr().out
    assert "v_max_up" in text and "v_max_down" in text and "MPC_Z_VEL_MAX_DN" in text


def _level_lane(n: int, altitude_m: float = 60.0, **kw):
    points = [[20.0, 25.0 * j, -altitude_m] for j in range(n)]
    return make_problem(
        points,
        u_max=14.0,
        v_max=10.0,
        v_blur=5.0,
        v_max_up=UP,
        v_max_down=DOWN,
        start_position=[0.0, 0.0, -altitude_m],
        **kw,
    )


def test_a_long_level_survey_warm_starts_inside_the_vertical_box():
    """The SOCP of a long level survey keeps a third of the vertical box in reserve; short or
    climbing surveys keep the problem's own box."""
    from onboard.planning.pipeline import WARM_START_VERTICAL_FRACTION, warm_start_problem

    long_level = _level_lane(40)
    warm = warm_start_problem(long_level)
    assert warm.v_up == pytest.approx(WARM_START_VERTICAL_FRACTION * UP)
    assert warm.v_down == pytest.approx(WARM_START_VERTICAL_FRACTION * DOWN)
    assert np.array_equal(warm.waypoints, long_level.waypoints)
    assert warm_start_problem(_level_lane(5)).v_up == UP
    climbing = make_problem(
        [[0.0, 25.0 * j, -60.0 - 0.5 * j] for j in range(40)],
        u_max=14.0,
        v_max=10.0,
        v_max_up=UP,
        v_max_down=DOWN,
    )
    assert warm_start_problem(climbing).v_up == UP


def test_vertical_bounds_no_longer_make_ipopt_crawl_on_a_long_lane():
    """One level lane of 40 viewpoints under PX4's vertical bounds: 98 IPOPT iterations from
    the SOCP's full vertical box (measured), 22 from the reserved one; the plan keeps the
    problem's full box (it may ride its bounds) and is verified against it."""
    problem = _level_lane(40)
    result = plan(problem)
    assert result.method == "nlp-ball" and result.status == "optimal", result.reason
    assert result.ipopt_iterations < 60
    assert result.verification.ok
    assert result.verification.max_climb_speed <= UP * (1.0 + 1e-6)
    assert result.verification.max_descent_speed <= DOWN * (1.0 + 1e-6)
    socp = plan(problem, method="socp")
    assert result.duration_s < socp.duration_s
