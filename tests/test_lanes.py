"""A long survey planned lane by lane: where it cuts, what it stitches, and that the
stitched plan is verified and no slower than the whole NLP's."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from planner_cases import SIH_AIRFRAME, SIH_LIMITS, lawnmower

from onboard.planning import lane_plan, lanes, pipeline
from onboard.planning.lane_parts import chunk_velocity
from onboard.planning.lanes import LANE_MARGIN_LEGS, find_cuts, tightened
from onboard.planning.pipeline import plan
from onboard.planning.problem import PlanningProblem
from onboard.planning.trajectory import PiecewiseThrustTrajectory
from onboard.planning.verify import verify

# 8 lanes of 25 viewpoints: 8 x 21 = 168 cut viewpoints, over lane_plan.LANES_MIN_CUTS
LANES, PER_LANE = 8, 25


def _survey(**limits: float | None) -> PlanningProblem:
    chosen: dict[str, float | None] = {"u_max": 14.0, "v_max": 10.0, "v_blur": 5.0}
    chosen.update(limits)
    return lawnmower(LANES, PER_LANE, 30.0, 20.0, **chosen)


def _whole(problem: PlanningProblem, monkeypatch: pytest.MonkeyPatch) -> float:
    """The whole NLP's time for the same problem, the lanes switched off."""
    with monkeypatch.context() as patched:
        patched.setattr(lane_plan, "LANES_MIN_CUTS", 10**9)
        whole = plan(problem)
    assert whole.method == "nlp-ball" and whole.verification.ok, whole.reason
    return whole.duration_s


def test_cuts_are_the_lane_interiors():
    problem = _survey()
    cuts = find_cuts(problem)
    margin = LANE_MARGIN_LEGS
    expected = {
        lane * PER_LANE + i for lane in range(LANES) for i in range(margin, PER_LANE - margin)
    }
    assert set(cuts) == expected
    # one lane class per flying direction, each passing its viewpoints at v_blur
    assert {lane.direction[1] for lane in cuts.values()} == {1.0, -1.0}
    assert all(lane.speed == 5.0 and not lane.cruise for lane in cuts.values())


def test_a_leg_that_differs_breaks_the_run_around_it():
    problem = _survey()
    moved = problem.waypoints.copy()
    moved[10, 1] += 1e-3  # one viewpoint of the first lane 1 mm off its spacing
    cuts = find_cuts(dataclasses.replace(problem, waypoints=moved))
    # the legs into and out of viewpoint 10 differ from their neighbours: no viewpoint with
    # one of them among its two legs on either side is cut
    assert not set(range(8, 13)) & set(cuts)
    assert {2, 3, 4, 5, 6, 7, 13, 14} <= set(cuts)


def _terminal_speed(problem: PlanningProblem) -> float:
    """The level lanes' terminal speed: the thrust's full horizontal share against drag."""
    horizontal = (problem.u_max**2 - problem.gravity[2] ** 2) ** 0.5
    return float(horizontal / problem.drag_per_s)


def test_a_lane_that_drag_holds_under_its_speed_cap_cruises_just_under_its_terminal_speed():
    # no v_blur: the lane would cruise at v_max, but 10 m/s is beyond what the thrust holds
    # against drag 2/s (5.0 m/s); the cruise only ever approaches that terminal speed
    problem = _survey(v_blur=None, drag_per_s=2.0)
    cuts = find_cuts(problem)
    terminal = _terminal_speed(problem)
    speed = lanes.DRAG_CRUISE_FRACTION * terminal
    # the climb to it from rest at full thrust, integrated (v' = a - k v, 1 ms steps)
    k, v, x = problem.drag_per_s, 0.0, 0.0
    while v < speed:
        v += (k * terminal - k * v) * 1e-3
        x += v * 1e-3
    ramp = lanes.drag_ramp_m(k * terminal, k, speed)
    assert ramp == pytest.approx(x, abs=0.05)
    margin = LANE_MARGIN_LEGS + math.ceil(ramp / 20.0)  # 20 m legs: 17.8 m, one more leg
    expected = {
        lane * PER_LANE + i for lane in range(LANES) for i in range(margin, PER_LANE - margin)
    }
    assert set(cuts) == expected
    assert all(lane.cruise and lane.margin_legs == margin for lane in cuts.values())
    (cut_speed,) = {lane.speed for lane in cuts.values()}
    assert cut_speed == pytest.approx(speed, rel=1e-9)


def test_a_v_blur_that_binds_just_under_the_terminal_speed_is_not_cut():
    # passing at v_blur = 0.97 of the terminal speed, the vehicle would be faster between the
    # viewpoints, and a run of six legs from rest cannot say how much: no passage is known
    drag = {"drag_per_s": 2.0}
    terminal = _terminal_speed(_survey(v_blur=None, **drag))
    assert find_cuts(_survey(v_blur=0.97 * terminal, **drag)) == {}
    # at 0.9 it is the periodic passage of a chunk, as without drag
    assert find_cuts(_survey(v_blur=0.9 * terminal, **drag))


def test_a_survey_held_by_drag_is_stitched_as_fast_as_the_whole_nlp(monkeypatch):
    problem = _survey(v_blur=None, drag_per_s=2.0)
    whole = _whole(problem, monkeypatch)
    monkeypatch.setattr(lane_plan, "LANES_MIN_CUTS", 100)  # 8 lanes x 17 = 136 cuts
    result = plan(problem)
    assert result.method == "nlp-lanes" and result.status == "optimal", result.reason
    assert verify(problem, result.trajectory).ok
    # the lanes cruise at 0.9997 of the terminal speed the whole NLP approaches (measured
    # 2.4e-4 over its time)
    assert result.duration_s <= whole * (1.0 + 1e-3)


@pytest.mark.parametrize(
    "limits",
    [
        {},
        {"v_blur": None},
        {"v_max_up": 3.0, "v_max_down": 1.5},
        {"v_blur": 5.0, **SIH_LIMITS, **SIH_AIRFRAME},
    ],
    ids=["v_blur", "no-v_blur", "px4-vertical", "sih-airframe"],
)
def test_stitched_plan_is_verified_and_as_fast_as_the_whole_nlp(limits, monkeypatch):
    problem = _survey(**limits)
    result = plan(problem)
    assert result.method == "nlp-lanes" and result.status == "optimal", result.reason
    assert verify(problem, result.trajectory).ok
    note = next(n for n in result.notes if n.startswith("nlp-lanes"))
    assert "168 mid-lane viewpoints" in note, note
    # Both are local optima, found from different starts: measured from 4.8e-4 under to
    # 4.8e-4 over the whole NLP's time on these and the bench's surveys (the lanes also fly
    # every bound 1e-5 inside, lanes.LANE_BOUND_MARGIN)
    assert result.duration_s <= _whole(problem, monkeypatch) * (1.0 + 1e-3)


def test_each_distinct_stretch_is_solved_once():
    attempts = pipeline._Attempts.starting(None)
    solved: list[PlanningProblem] = []

    def solve(sub: PlanningProblem) -> PiecewiseThrustTrajectory | None:
        solved.append(sub)
        return pipeline._segment(sub, attempts)

    found = lane_plan.plan_by_lanes(
        tightened(_survey()),
        solve,
        lambda exact, warm: pipeline._segment_exact(exact, warm, attempts),
    )
    assert isinstance(found, lane_plan.LanePlan)
    # two lane chunks (then each one's periodic leg), the climb-in, a left and a right turn
    # and the last lane's end: six pipeline solves of eight for 200 viewpoints
    assert len(solved) == 6 and found.solves == 8, (len(solved), found.solves)


def test_a_tight_turn_is_also_solved_from_rest_to_rest(monkeypatch):
    # the seed paper's flight: 10.5 N/kg leaves 3.7 m/s^2 to turn from 8 m/s between lanes
    # 9.5 m apart. Held at the cuts' 8 m/s, the turn's SOCP warm start needed a time scale of
    # 4.3 (2.1 from rest to rest) and its NLP answer stayed 72 % slower than the whole NLP.
    problem = lawnmower(3, 5, 9.4896, 6.4414, u_max=10.5, v_max=12.0, v_blur=8.0)
    whole = _whole(problem, monkeypatch)
    monkeypatch.setattr(lane_plan, "LANES_MIN_CUTS", 1)
    starts: list[bool] = []
    slow_start = lane_plan._slow_start

    def spy(direct: lane_plan.ShortPlan | None, extended: PlanningProblem) -> bool:
        starts.append(slow_start(direct, extended))
        return starts[-1]

    monkeypatch.setattr(lane_plan, "_slow_start", spy)
    result = plan(problem)
    assert result.method == "nlp-lanes" and result.verification.ok, result.reason
    assert any(starts), starts
    assert result.duration_s <= whole * 1.005  # measured 0.29 % over


def test_a_stretch_without_an_nlp_plan_falls_back_to_the_whole_nlp(monkeypatch):
    monkeypatch.setattr(pipeline, "_segment_exact", lambda exact, warm, attempts: None)
    result = plan(_survey())
    assert result.method == "nlp-ball" and result.status == "optimal"
    assert "nlp-lanes: the periodic leg of 2 lane(s) failed" in result.reason
    assert result.verification.ok


def test_a_time_limit_ends_in_a_verified_plan():
    result = plan(_survey(), time_limit_s=0.05)
    assert result.verification.ok
    assert result.status in {"time_limit", "optimal"}
    if result.status == "time_limit":
        assert "time limit 0.05 s reached" in result.reason


def test_a_chunk_whose_middle_passes_differently_is_not_periodic():
    # six legs along north at 1 m/s^2 from rest: the viewpoints pass at 1, 2, ... 6 m/s
    speeding = PiecewiseThrustTrajectory(
        np.zeros(3), np.zeros(3), np.ones(6),
        np.tile([1.0, 0.0, -9.81], (6, 1)), (-1, 0, 1, 2, 3, 4, 5),
    )  # fmt: skip
    north = next(iter(find_cuts(_survey()).values()))
    north = dataclasses.replace(north, direction=(1.0, 0.0, 0.0))
    assert chunk_velocity(speeding, north) is None
    level = PiecewiseThrustTrajectory(
        np.zeros(3), np.array([2.0, 0.0, 0.0]), np.full(6, 0.5),
        np.tile([0.0, 0.0, -9.81], (6, 1)), (-1, 0, 1, 2, 3, 4, 5),
    )  # fmt: skip
    passage = chunk_velocity(level, north)
    assert passage is not None and np.allclose(passage, [2.0, 0.0, 0.0])


def test_tightened_pulls_every_bound_in():
    problem = _survey(**SIH_LIMITS, **SIH_AIRFRAME, min_thrust_up=2.0)
    inner = tightened(problem)
    shrink = 1.0 - lanes.LANE_BOUND_MARGIN
    for name in ("u_max", "v_max", "v_max_up", "v_max_down", "v_max_horizontal", "tilt_max_deg"):
        assert getattr(inner, name) == pytest.approx(getattr(problem, name) * shrink, rel=1e-12)
    assert inner.v_blur == pytest.approx(5.0 * shrink)
    assert inner.min_thrust_up > problem.min_thrust_up
    assert np.array_equal(inner.waypoints, problem.waypoints)
