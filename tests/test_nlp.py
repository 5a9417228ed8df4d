"""The free-step NLP: faster than its warm start, sphere on the sphere, K = 3 beats K = 1."""

from __future__ import annotations

import math

import numpy as np
from planner_cases import lawnmower, paper_grid

from onboard.planning.dynamics import ThrustBall
from onboard.planning.nlp import WarmStart, solve_nlp
from onboard.planning.pipeline import plan
from onboard.planning.problem import make_problem
from onboard.planning.socp import solve_socp
from onboard.planning.verify import verify


def _solve(problem, sphere=False, time_limit_s=None):
    warm = solve_socp(problem)
    thrust_set = ThrustBall.of(problem, sphere=sphere)
    result = solve_nlp(
        problem,
        warm.layout,
        WarmStart(warm.dt, warm.thrust, warm.knot_velocities),
        thrust_set=thrust_set,
        time_limit_s=time_limit_s,
    )
    return warm, result


def test_ball_beats_the_warm_start_on_the_paper_grid():
    warm, result = _solve(paper_grid())
    assert result.success, result.return_status
    assert result.duration_s < 0.95 * warm.dt.sum()
    assert result.duration_s < 17.0  # the paper reports 16.3 s for its NLP on this grid


def test_sphere_keeps_full_thrust_on_every_piece():
    problem = paper_grid()
    _, result = _solve(problem, sphere=True)
    assert result.success, result.return_status
    live = result.dt > 1e-6
    assert np.allclose(np.linalg.norm(result.thrust[live], axis=1), problem.u_max, rtol=1e-5)


def test_k3_beats_k1_where_v_max_binds():
    """A 120 m leg must accelerate, cruise at v_max and brake: K = 1 has no cruise piece."""

    def straight(k):
        return make_problem([[0, 0, -20], [120, 0, -20]], u_max=12.0, v_max=8.0, switching_points=k)

    _, k1 = _solve(straight(1))
    k3 = plan(straight(3))
    assert k1.success and k3.verification.ok
    a = math.sqrt(12.0**2 - 9.81**2)  # level flight: ramp to v_max, cruise, ramp down
    level = 2 * 8.0 / a + (120.0 - 8.0**2 / a) / 8.0
    assert k3.duration_s <= level * 1.002
    assert k1.duration_s > 1.03 * k3.duration_s
    # a straight leg is not refined (no turn to gain on): plan() keeps K = 1's answer
    alone = plan(straight(1))
    assert alone.verification.ok and alone.method == "nlp-ball"
    assert not any("refined" in note for note in alone.notes), alone.notes
    assert alone.duration_s > 1.03 * k3.duration_s


def test_solver_structure_is_cached_per_shape():
    first = _solve(lawnmower(2, 3, 10.0, 10.0, u_max=12.0, v_max=10.0))[1]
    again = _solve(lawnmower(2, 3, 15.0, 12.0, u_max=13.0, v_max=7.0))[1]
    assert again.build_time_s == 0.0
    assert first.success and again.success
    assert again.duration_s != first.duration_s


def test_wall_time_limit_stops_ipopt():
    problem = lawnmower(4, 6, 20.0, 20.0, u_max=12.0, v_max=10.0, v_blur=4.0)
    _, result = _solve(problem, time_limit_s=1e-6)
    assert not result.success
    assert result.return_status == "Maximum_WallTime_Exceeded"
    assert result.iterations <= 2


def test_nlp_output_verifies_after_the_re_shoot():
    from onboard.planning.pipeline import _trajectory

    problem = lawnmower(3, 4, 20.0, 30.0, u_max=14.0, v_max=10.0, v_blur=5.0)
    warm, result = _solve(problem)
    traj = _trajectory(problem, warm.layout, result.dt, result.thrust, result.knot_velocities)
    report = verify(problem, traj)
    assert report.ok, report.failures
    assert report.max_waypoint_error_m < 1e-6
    assert report.max_waypoint_speed <= 5.0 * (1 + 1e-6)


def test_mumps_runs_on_one_blas_thread():
    """CasADi's OpenBLAS is set to one thread once a solver exists (the second thread only
    spun: onboard.planning.blas)."""
    import ctypes
    from pathlib import Path

    import casadi as ca

    from onboard.planning import blas

    _, result = _solve(paper_grid())
    assert result.success
    assert blas.single_threaded_blas()
    library = ctypes.CDLL(str(Path(ca.__file__).parent / blas._LIBRARY))
    assert library.openblas_get_num_threads() == 1
