"""plan(): the chain of attempts, its fallbacks, and that nothing unverified gets out."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from planner_cases import SIH_AIRFRAME, SIH_LIMITS, lawnmower, paper_grid, paper_grid_points

from onboard.planning import pipeline
from onboard.planning.baselines import bang_singular_bang
from onboard.planning.nlp import NlpResult
from onboard.planning.pipeline import PlanningFailed, plan
from onboard.planning.planfile import plan_to_json, problem_from_json
from onboard.planning.problem import ProblemError, make_problem
from onboard.planning.reference import limit_result
from onboard.planning.socp import SocpFailed
from onboard.planning.trajectory import PiecewiseThrustTrajectory
from onboard.planning.verify import verify


def test_paper_grid():
    result = plan(paper_grid())
    assert result.method == "nlp-ball" and result.status == "optimal"
    assert result.verification.ok
    assert 15.0 < result.duration_s < 17.0  # paper: 16.3 s (NLP), 17.5 s (bang-bang)
    socp = plan(paper_grid(), method="socp")
    assert socp.method == "socp" and socp.verification.ok
    assert result.duration_s < socp.duration_s
    assert set(result.timings_s) >= {"socp", "nlp", "total"}
    assert result.ipopt_iterations > 0
    assert len(result.trajectory.waypoint_times) == 12


def test_beats_bang_singular_bang_when_the_baseline_exists():
    pytest.importorskip("onboard.planning.baselines")
    ours = plan(paper_grid())
    baseline = plan(paper_grid(), method="bangbang")
    assert baseline.verification.ok and baseline.method == "bangbang"
    # the paper: 16.3 s against 17.5 s; measured 16.47 s against 17.42 s
    assert ours.duration_s <= 0.95 * baseline.duration_s


def test_duplicates_are_merged_and_said():
    points = [[0, 0, -10], [10, 0, -10], [10, 0, -10], [10, 10, -10]]
    problem = make_problem(points, u_max=12.0, v_max=10.0)
    result = plan(problem)
    assert problem.n_waypoints == 3
    assert any("duplicates" in n for n in result.notes)
    assert result.verification.ok
    assert result.method == "nlp-ball" and result.status == "optimal", result.reason
    # a level right-angle corner: K = 3 pieces per leg are 1.03 % above the limit here
    # (measured), and below the bang-singular-bang baseline
    baseline = bang_singular_bang(problem)
    assert verify(problem, baseline).ok
    assert result.duration_s <= baseline.duration, (result.duration_s, baseline.duration)


def test_moving_start_off_the_first_waypoint():
    problem = make_problem(
        [[0, 0, -10], [20, 0, -10], [20, 20, -12]],
        u_max=12.0,
        v_max=8.0,
        v_blur=3.0,
        start_position=[-10, -5, -8],
        start_velocity=[2.0, 1.0, 0.0],
        end_velocity=[0.0, 1.0, 0.0],
    )
    result = plan(problem)
    assert result.verification.ok and result.method.startswith("nlp")
    assert result.status == "optimal", result.reason
    limit = limit_result(problem, result.trajectory).trajectory.duration
    assert result.duration_s <= 1.01 * limit, (result.duration_s, limit)
    assert np.allclose(
        result.trajectory.sample(result.duration_s - 1e-9).velocity, [0.0, 1.0, 0.0], atol=1e-3
    )


def test_one_viewpoint_away_from_the_start_is_a_one_leg_plan():
    """An area smaller than one picture is one viewpoint: its leg runs from the start."""
    problem = make_problem(
        [[30.0, 30.0, -40.0]],
        v_blur=3.0,
        start_position=[0.0, 0.0, -10.0],
        **SIH_LIMITS,
        **SIH_AIRFRAME,
    )
    result = plan(problem)
    assert result.verification.ok and result.method == "nlp-ball", result.reason
    assert result.status == "optimal", result.reason
    end = result.trajectory.sample(result.duration_s - 1e-9)
    assert np.allclose(end.position, [30.0, 30.0, -40.0], atol=1e-2)
    baseline = plan(problem, method="bangbang")
    assert baseline.verification.ok and result.duration_s <= baseline.duration_s
    # PLAN.json's echo decodes back, as for any plan
    echo = problem_from_json(plan_to_json(result)["problem"])
    assert echo.n_waypoints == 1 and np.allclose(echo.r0, [0.0, 0.0, -10.0])


def test_one_viewpoint_on_the_start_is_refused_by_name():
    for start in (None, [30.0, 30.0, -40.0]):
        with pytest.raises(ProblemError, match="waypoints_ned: needs at least 2 distinct"):
            make_problem([[30.0, 30.0, -40.0]], u_max=12.0, v_max=10.0, start_position=start)
    with pytest.raises(ProblemError, match="waypoints_ned: must be N x 3, N >= 1"):
        make_problem(np.zeros((0, 3)), u_max=12.0, v_max=10.0, start_position=[0, 0, -10])


def test_time_limit_returns_a_verified_fallback():
    problem = lawnmower(4, 6, 20.0, 20.0, u_max=12.0, v_max=10.0, v_blur=4.0)
    result = plan(problem, time_limit_s=1e-4)
    assert result.status == "time_limit"
    assert result.verification.ok
    assert "time limit" in result.reason


def test_a_lying_nlp_never_leaves_plan(monkeypatch):
    """An NLP that claims success with a bad trajectory is caught by the verifier."""
    real = pipeline.solve_nlp

    def liar(*args, **kwargs):
        honest = real(*args, **kwargs)
        return dataclasses.replace(honest, dt=honest.dt * 0.5, success=True)

    def no_polish(*args, **kwargs):
        raise SocpFailed("disabled by the test")

    monkeypatch.setattr(pipeline, "solve_nlp", liar)
    monkeypatch.setattr(pipeline, "polish", no_polish)
    result = plan(paper_grid())
    assert result.method == "socp" and result.status == "fallback"
    assert result.verification.ok
    assert "verification failed" in result.reason


def test_ipopt_failure_moves_down_the_chain(monkeypatch):
    real = pipeline.solve_nlp

    def ball_fails(problem, layout, warm, **kwargs):
        honest = real(problem, layout, warm, **kwargs)
        if not kwargs["thrust_set"].sphere and layout.pieces_per_leg == 4:
            return dataclasses.replace(honest, success=False, return_status="Restoration_Failed")
        return honest

    monkeypatch.setattr(pipeline, "solve_nlp", ball_fails)
    result = plan(paper_grid())
    assert result.method == "nlp-sphere"
    assert "nlp-ball: IPOPT Restoration_Failed" in result.reason


def test_more_switching_points_when_both_thrust_sets_fail(monkeypatch):
    real = pipeline.solve_nlp

    def coarse_fails(problem, layout, warm, **kwargs):
        honest = real(problem, layout, warm, **kwargs)
        if layout.pieces_per_leg == 4:
            return dataclasses.replace(
                honest, success=False, return_status="Maximum_Iterations_Exceeded"
            )
        return honest

    monkeypatch.setattr(pipeline, "solve_nlp", coarse_fails)
    result = plan(paper_grid())
    assert result.method == "nlp-ball-K7"
    assert result.trajectory.n_pieces == 11 * 8
    assert result.verification.ok


def test_stop_and_go_when_the_socp_fails(monkeypatch):
    def broken(*args, **kwargs):
        raise SocpFailed("Clarabel: NumericalError")

    monkeypatch.setattr(pipeline, "solve_socp", broken)
    result = plan(paper_grid())
    assert result.method == "stop-and-go" and result.status == "fallback"
    assert result.verification.ok


def _nlp_always_fails(monkeypatch):
    real = pipeline.solve_nlp

    def failing(problem, layout, warm, **kwargs):
        honest = real(problem, layout, warm, **kwargs)
        return dataclasses.replace(honest, success=False, return_status="Restoration_Failed")

    monkeypatch.setattr(pipeline, "solve_nlp", failing)


def test_fallback_is_the_faster_of_the_socp_and_stop_and_go(monkeypatch):
    _nlp_always_fails(monkeypatch)
    # moving fast away from the first viewpoint: the SOCP's fixed-step time scale flies
    # ~150 s where stop-and-go flies ~19 s (found by fuzzing onboard plan --time-limit)
    away = make_problem(
        np.array([[0, 0, -30], [20, 0, -30], [40, 0, -30], [40, 15, -30], [20, 15, -30]]),
        u_max=12.0,
        v_max=10.0,
        v_blur=3.0,
        v_max_up=3.0,
        v_max_down=1.5,
        start_position=[-0.5, 0.0, -30.0],
        start_velocity=[-5.0, 0.0, 0.0],
    )
    socp = plan(away, method="socp")
    result = plan(away)
    assert result.method == "stop-and-go" and result.status == "fallback"
    assert result.verification.ok
    assert result.duration_s < 0.5 * socp.duration_s
    assert any("faster than the SOCP" in note for note in result.notes)
    # where the SOCP is the faster, it stays the fallback
    grid = plan(paper_grid())
    assert grid.method == "socp" and grid.duration_s < pipeline.stop_and_go(paper_grid()).duration


def test_planning_failed_only_when_nothing_verifies(monkeypatch):
    def broken(*args, **kwargs):
        raise SocpFailed("Clarabel: NumericalError")

    def bad_stop_and_go(problem):
        return PiecewiseThrustTrajectory(
            problem.r0, problem.v0, np.array([1.0]), np.array([[0.0, 0.0, -9.81]]), (-1, 0)
        )

    monkeypatch.setattr(pipeline, "solve_socp", broken)
    monkeypatch.setattr(pipeline, "stop_and_go", bad_stop_and_go)
    with pytest.raises(PlanningFailed, match="no verified trajectory"):
        plan(paper_grid())


def test_bad_arguments():
    with pytest.raises(ValueError, match="method"):
        plan(paper_grid(), method="fastest")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="time_limit_s"):
        plan(paper_grid(), time_limit_s=0.0)


def test_nlp_result_fields_are_what_the_pipeline_reads():
    names = {f.name for f in dataclasses.fields(NlpResult)}
    assert {"dt", "thrust", "knot_velocities", "success", "return_status"} <= names


def test_polish_repairs_an_nlp_answer_the_re_shoot_cannot(monkeypatch):
    """Pieces 0.03 % too short miss the limits; the convex polish rescales them onto the set."""
    real = pipeline.solve_nlp

    def short(*args, **kwargs):
        honest = real(*args, **kwargs)
        return dataclasses.replace(honest, dt=honest.dt * (1 - 3e-4))

    monkeypatch.setattr(pipeline, "solve_nlp", short)
    problem = lawnmower(3, 4, 20.0, 30.0, u_max=14.0, v_max=10.0, v_blur=5.0)
    result = plan(problem)
    assert result.method == "nlp-ball" and result.verification.ok
    assert any("polished" in n for n in result.notes)
    assert "polish" in result.timings_s


def test_sharp_turns_are_refined_to_within_a_hair_of_an_independent_limit():
    """+-150 deg zigzag at v_blur 2: K = 3 alone is 0.67 % above the limit refined from
    stop-and-go (measured); the split K = 7 refinement lands within 0.1 % of it."""
    from onboard.planning.stopgo import stop_and_go

    half = np.radians(75.0)
    points = [np.array([0.0, 0.0, -30.0])]
    for i in range(9):
        heading = half if i % 2 == 0 else -half
        points.append(points[-1] + 20.0 * np.array([np.cos(heading), np.sin(heading), 0.0]))
    problem = make_problem(np.array(points), u_max=14.0, v_max=10.0, v_blur=2.0)
    result = plan(problem)
    assert result.method == "nlp-ball" and result.status == "optimal", result.reason
    assert any("refined to K = 7" in note for note in result.notes), result.notes
    independent = limit_result(problem, stop_and_go(problem)).trajectory
    assert verify(problem, independent).ok
    assert result.duration_s <= 1.003 * independent.duration, (
        result.duration_s,
        independent.duration,
    )


def test_the_airframe_model_is_refined_too():
    """PX4 SIH's airframe (drag 1 /s, 45 deg tilt cone, 12 m/s horizontal norm) on the paper's
    grid: K = 3 alone was 0.27 % above the independent-start limit (bench/planner.py
    sih-paper-grid, 16.26 s), the K = 7 refinement 0.04 %; its own iteration cap lets it
    finish (80 cut it off)."""
    result = plan(make_problem(paper_grid_points(), **SIH_LIMITS, **SIH_AIRFRAME))
    assert result.method == "nlp-ball" and result.status == "optimal", result.reason
    refined = [note for note in result.notes if "refined to K = 7" in note]
    assert refined, result.notes
    assert result.verification.ok and result.verification.drag_per_s == 1.0
    assert result.duration_s <= 16.26 * 1.002, result.duration_s


def test_the_papers_method_is_measured_on_our_code_and_ours_beats_it():
    """bench/planner.py's K = 1 / K = 3 rows: the sphere at K switching points per leg, one
    NLP, no refinement. On the paper's grid both settings reach their own NLP answer (K + 1
    pieces per leg, every thrust on the sphere) and ours is faster than either."""
    problem = paper_grid()
    ours = plan(problem)
    for k in (1, 3):
        paper = pipeline.plan_paper(problem, k)
        assert (paper.method, paper.status) == (f"paper-K{k}", "optimal")
        assert paper.verification.ok and verify(problem, paper.trajectory).ok
        assert paper.trajectory.dt.size == (k + 1) * (problem.n_waypoints - 1)
        live = paper.trajectory.dt > 1e-6
        norms = np.linalg.norm(paper.trajectory.thrust[live], axis=1)
        assert np.allclose(norms, problem.u_max, rtol=1e-4)
        assert ours.duration_s < paper.duration_s
    assert pipeline.plan_paper(problem, 1).duration_s > pipeline.plan_paper(problem, 3).duration_s


def test_the_papers_sphere_cannot_fly_under_a_tilt_limit_and_falls_back():
    """|u| = u_max inside PX4's 45 deg tilt cone always climbs (u_z <= -u_max cos 45 < -g at
    u_max 16): the paper's setting has no level answer there, and says so."""
    problem = make_problem(paper_grid_points(), **SIH_LIMITS, **SIH_AIRFRAME)
    paper = pipeline.plan_paper(problem, 3)
    assert paper.status == "fallback" and paper.method == "socp"
    assert "IPOPT" in paper.reason
    assert verify(problem, paper.trajectory).ok


def test_the_papers_settings_are_checked():
    with pytest.raises(ValueError, match="switching_points"):
        pipeline.plan_paper(paper_grid(), 0)


def test_the_baseline_failing_falls_back_instead_of_raising():
    """``method="bangbang"`` let IPOPT's failure on the box out of plan() as a
    ReferenceSolveError (a traceback from ``onboard plan --method bangbang``): a 10 m climb at
    1 mm/s is "Infeasible_Problem_Detected" for it, a 1 mm/s horizontal cap runs out of
    iterations. Stop-and-go flies both, verified."""
    climb = make_problem([[0, 0, -10], [0, 0, -20]], u_max=12.0, v_max=8.0, v_max_up=1e-3)
    result = plan(climb, method="bangbang")
    assert result.method == "stop-and-go" and result.status == "fallback"
    assert result.verification.ok and "bang-singular-bang: IPOPT ended with" in result.reason
    slow = make_problem(
        [[0, 0, -10], [20, 0, -10], [20, 10, -10]], u_max=12.0, v_max=8.0, v_max_horizontal=1e-3
    )
    limited = plan(slow, method="bangbang", time_limit_s=1e-3)  # IPOPT's wall clock, too
    assert limited.method == "stop-and-go" and limited.status == "time_limit"
    assert limited.verification.ok and "Maximum_WallTime_Exceeded" in limited.reason
