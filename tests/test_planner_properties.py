"""Property tests: what plan() returns on random problems is the method's own optimum.

plan() only ever returns verified trajectories, so re-running the verifier shows little: a
planner that always fell back to stop-and-go would pass it. These check what matters: the
NLP chain reached an optimum, and its time is no worse than the bang-singular-bang baseline
(per-axis box thrust, which the thrust ball contains) whenever that baseline is itself a
valid plan, else within 2 % of the limit solver's, and strictly better than stopping at
every viewpoint.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from planner_cases import lawnmower

from onboard.planning.baselines import bang_singular_bang
from onboard.planning.pipeline import Plan, plan
from onboard.planning.problem import PlanningProblem, make_problem
from onboard.planning.reference import limit_result
from onboard.planning.stopgo import stop_and_go
from onboard.planning.verify import verify

#: Solver tolerances: the NLP's local optimum against the baseline's.
BASELINE_SLACK = 1.01
#: The planner's K + 1 pieces against the near-continuous limit: <= 1.003 on the benchmark's
#: surveys, up to ~1 % on sharp corners (measured 1.0103 on a level right angle).
LIMIT_SLACK = 1.02


def assert_reaches_the_optimum(problem: PlanningProblem, result: Plan) -> None:
    assert result.method.startswith("nlp") and result.status == "optimal", (
        result.method,
        result.status,
        result.reason,
    )
    assert result.verification.ok, result.verification.failures
    assert verify(problem, result.trajectory).ok  # and again, independently of the Plan
    stop_go = stop_and_go(problem).duration
    assert result.duration_s < stop_go, (result.duration_s, stop_go)
    baseline = bang_singular_bang(problem)
    if verify(problem, baseline).ok:
        assert result.duration_s <= BASELINE_SLACK * baseline.duration, (
            result.duration_s,
            baseline.duration,
        )
        return
    # no baseline to beat: the yardstick is the 16-pieces-per-leg limit refined from ours
    limit = limit_result(problem, result.trajectory).trajectory.duration
    assert result.duration_s <= LIMIT_SLACK * limit, (result.duration_s, limit)


@settings(max_examples=12)
@given(
    lanes=st.integers(2, 4),
    per_lane=st.integers(2, 4),
    lane_spacing=st.floats(5.0, 40.0),
    point_spacing=st.floats(5.0, 60.0),
    u_max=st.floats(10.0, 16.0),
    v_max=st.floats(2.0, 14.0),
    v_blur=st.one_of(st.none(), st.floats(1.0, 10.0)),
    k=st.integers(1, 3),
)
def test_random_lawnmowers(lanes, per_lane, lane_spacing, point_spacing, u_max, v_max, v_blur, k):
    problem = lawnmower(
        lanes,
        per_lane,
        lane_spacing,
        point_spacing,
        u_max=u_max,
        v_max=v_max,
        v_blur=v_blur,
        switching_points=k,
    )
    assert_reaches_the_optimum(problem, plan(problem))


coordinate = st.floats(-60.0, 60.0)


@settings(max_examples=12)
@given(
    points=st.lists(
        st.tuples(coordinate, coordinate, st.floats(-40.0, 0.0)), min_size=2, max_size=6
    ),
    start_velocity=st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-1.0, 1.0)),
    v_blur=st.one_of(st.none(), st.floats(3.5, 8.0)),
    off_start=st.booleans(),
)
def test_random_3d_waypoints(points, start_velocity, v_blur, off_start):
    arr = np.array(points)
    if np.max(np.linalg.norm(np.diff(arr, axis=0), axis=1)) < 1.0:
        arr[-1] += 5.0
    start = arr[0] + np.array([3.0, -2.0, 1.0]) if off_start else None
    problem = make_problem(
        arr,
        u_max=13.0,
        v_max=9.0,
        v_blur=v_blur,
        start_position=start,
        start_velocity=start_velocity if off_start else None,
    )
    assert_reaches_the_optimum(problem, plan(problem))


@settings(max_examples=8)
@given(
    n_points=st.integers(3, 8),
    leg_m=st.floats(8.0, 30.0),
    turn_deg=st.floats(60.0, 175.0),
    v_blur=st.floats(1.0, 5.0),
)
def test_random_zigzags(n_points, leg_m, turn_deg, v_blur):
    """Sharp reversals at a low v_blur, where K + 1 pieces per leg are weakest."""
    half = np.radians(turn_deg) / 2.0
    points = [np.array([0.0, 0.0, -30.0])]
    for i in range(n_points - 1):
        heading = half if i % 2 == 0 else -half
        points.append(points[-1] + leg_m * np.array([np.cos(heading), np.sin(heading), 0.0]))
    problem = make_problem(np.array(points), u_max=14.0, v_max=10.0, v_blur=v_blur)
    assert_reaches_the_optimum(problem, plan(problem))
