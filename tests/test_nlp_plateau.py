"""The NLP's plateau stop: a solve that creeps ends early, on a feasible iterate, verified."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from planner_cases import SIH_AIRFRAME, SIH_LIMITS, paper_grid, paper_grid_points

from onboard.planning import nlp
from onboard.planning.nlp import PLATEAU_STATUS, WarmStart, solve_nlp
from onboard.planning.pipeline import _trajectory, plan
from onboard.planning.problem import make_problem
from onboard.planning.socp import solve_socp
from onboard.planning.verify import verify


def _sih_paper_grid():
    """PX4 SIH's airframe on the paper's grid: its K = 7 refinement crept for 231 iterations."""
    return make_problem(paper_grid_points(), v_blur=None, **SIH_LIMITS, **SIH_AIRFRAME)


def test_a_creeping_solve_stops_on_its_plateau(monkeypatch: pytest.MonkeyPatch) -> None:
    problem = _sih_paper_grid()
    stopped = plan(problem)
    monkeypatch.setattr(nlp, "PLATEAU", dataclasses.replace(nlp.PLATEAU, min_iterations=10**9))
    tight = plan(problem)
    assert not any(PLATEAU_STATUS in note for note in tight.notes), tight.notes
    # the stop is visible, the plan is optimal-class and verified, without the polish
    assert any(PLATEAU_STATUS in note for note in stopped.notes), stopped.notes
    assert stopped.status == "optimal"
    assert stopped.method == "nlp-ball"
    assert not any("polished" in note for note in stopped.notes), stopped.notes
    assert verify(problem, stopped.trajectory).ok
    # far fewer iterations (measured 156 against 298) for the same survey time to 1e-3
    assert stopped.ipopt_iterations < 0.7 * tight.ipopt_iterations
    assert stopped.duration_s <= tight.duration_s * (1.0 + 1e-3)


def test_only_a_feasible_iterate_after_the_minimum_ends_the_solve(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A rule that would stop on any iterate that is the best so far: without the feasibility
    test it ends at its minimum iteration on an iterate the re-shoot cannot repair (measured:
    a waypoint missed by 2 cm); with it, it waits for a feasible one that verifies."""
    problem = _sih_paper_grid()
    warm = solve_socp(problem)
    start = WarmStart(warm.dt, warm.thrust, warm.knot_velocities)
    eager = nlp.Plateau(min_iterations=12, window=1, relative_gain=1.0, constr_viol=np.inf)
    monkeypatch.setattr(nlp, "PLATEAU", eager)
    reckless = solve_nlp(problem, warm.layout, start)
    assert reckless.return_status == PLATEAU_STATUS
    assert reckless.iterations == eager.min_iterations
    monkeypatch.setattr(nlp, "PLATEAU", dataclasses.replace(eager, constr_viol=1e-5))
    result = solve_nlp(problem, warm.layout, start)
    assert result.success and result.return_status == PLATEAU_STATUS
    assert result.iterations > eager.min_iterations
    trajectory = _trajectory(problem, warm.layout, result.dt, result.thrust, result.knot_velocities)
    assert verify(problem, trajectory).ok


def test_an_iteration_cap_is_named_as_such() -> None:
    """The callback's stop keeps its cause: a spent cap is not a wall-time stop."""
    problem = paper_grid()
    warm = solve_socp(problem)
    result = solve_nlp(
        problem,
        warm.layout,
        WarmStart(warm.dt, warm.thrust, warm.knot_velocities),
        max_iterations=3,
    )
    assert not result.success
    assert result.return_status == "Maximum_Iterations_Exceeded"
    assert result.iterations <= 4
