"""A horizontal speed bound per leg (``v_max_horizontal_legs``): lanes cruise under a cap
while the transits between them may sprint, in every solver and in the verifier."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from onboard.planning.leg_speed import knot_horizontal_bounds, leg_bound
from onboard.planning.legs import make_layout
from onboard.planning.pipeline import plan
from onboard.planning.problem import ProblemError, make_problem
from onboard.planning.stopgo import stop_and_go
from onboard.planning.verify import verify, verify_sampled

CAP = 4.0
# two lanes of three viewpoints 10 m apart (north), 20 m apart (east): leg 3 is the turn
WAYPOINTS = [
    [0.0, 0.0, -20.0],
    [10.0, 0.0, -20.0],
    [20.0, 0.0, -20.0],
    [20.0, 20.0, -20.0],
    [10.0, 20.0, -20.0],
    [0.0, 20.0, -20.0],
]
LANES = [math.inf, CAP, CAP, math.inf, CAP, CAP]  # the leg into each waypoint


def _problem(legs: object | None = LANES, **overrides: object) -> object:
    arguments: dict[str, object] = dict(
        u_max=16.0,
        v_max=10.0,
        v_blur=5.0,
        drag_per_s=1.0,
        tilt_max_deg=35.0,
        v_max_horizontal=12.0,
        v_max_up=3.0,
        v_max_down=1.5,
        v_max_horizontal_legs=legs,
    )
    arguments.update(overrides)
    return make_problem(WAYPOINTS, **arguments)


def _leg_speeds(trajectory: object, n: int) -> np.ndarray:
    """The largest horizontal speed sampled on the leg into each waypoint."""
    t = np.linspace(0.0, trajectory.duration, 4000)
    v = trajectory.sample(t).velocity
    leg = np.minimum(np.searchsorted(np.asarray(trajectory.waypoint_times), t, "left"), n - 1)
    fastest = np.zeros(n)
    np.maximum.at(fastest, leg, np.hypot(v[:, 0], v[:, 1]))
    return fastest


@pytest.mark.parametrize(
    ("legs", "field"),
    [
        ([4.0] * 5, "v_max_horizontal_legs"),  # one per waypoint
        ([4.0, 4.0, -1.0, 4.0, 4.0, 4.0], "v_max_horizontal_legs[2]"),
        ([4.0, 4.0, 4.0, 0.0, 4.0, 4.0], "v_max_horizontal_legs[3]"),
        ([4.0, float("nan"), 4.0, 4.0, 4.0, 4.0], "v_max_horizontal_legs[1]"),
        ("fast", "v_max_horizontal_legs"),
    ],
)
def test_bad_leg_bounds_are_refused_with_the_field(legs: object, field: str) -> None:
    with pytest.raises(ProblemError) as error:
        _problem(legs)
    assert error.value.field == field


def test_a_merged_viewpoint_keeps_the_tighter_leg_bound_and_inf_means_none() -> None:
    problem = make_problem(
        [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 0.0, 0.0]],
        u_max=16.0,
        v_max=10.0,
        v_max_horizontal_legs=[math.inf, 5.0, 3.0],
    )
    assert problem.n_waypoints == 2
    assert problem.v_max_horizontal_legs.tolist() == [math.inf, 3.0]
    assert leg_bound(problem, 0) is None and leg_bound(problem, 1) == 3.0
    assert leg_bound(replace(problem, v_max_horizontal=2.0), 1) == 2.0  # the tighter


def test_a_waypoints_knot_takes_the_tighter_of_its_two_legs() -> None:
    problem = _problem(start_position=[-10.0, 0.0, -20.0])
    layout = make_layout(problem, 1)  # 2 pieces a leg; leg 0 from the start
    bounds = knot_horizontal_bounds(problem, layout)
    assert bounds.shape == (layout.n_pieces + 1,)
    # leg 0 (start -> waypoint 0) and leg 1 (-> waypoint 1) have their own; inner knots
    # of a leg get its bound, the knot between them the tighter
    assert bounds[1] == 12.0 and bounds[2] == CAP and bounds[3] == CAP
    assert bounds[7] == 12.0 and bounds[8] == CAP  # the turn (leg into waypoint 3), its end
    assert knot_horizontal_bounds(_problem(None, v_max_horizontal=None), layout) is None


def test_lanes_cruise_under_their_cap_and_the_turn_sprints() -> None:
    capped = plan(_problem())
    assert capped.verification.ok, capped.verification.failures
    assert capped.method.startswith("nlp")
    speeds = _leg_speeds(capped.trajectory, len(WAYPOINTS))
    lanes = np.isfinite(LANES)
    assert np.all(speeds[lanes] <= CAP * (1 + 1e-6))
    assert speeds[3] > CAP + 0.5  # the turn between the lanes is not held to the lanes' cap
    # the same lanes with the cap everywhere: slower, by the turn
    everywhere = plan(_problem(None, v_max_horizontal=CAP))
    assert everywhere.verification.ok
    assert capped.duration_s < everywhere.duration_s - 0.2
    # the SOCP warm start alone obeys the same bounds
    socp = plan(_problem(), method="socp")
    assert socp.verification.ok
    assert np.all(_leg_speeds(socp.trajectory, len(WAYPOINTS))[lanes] <= CAP * (1 + 1e-6))


def test_the_verifier_refuses_a_lane_flown_above_its_bound() -> None:
    free = plan(_problem(None))
    assert free.verification.ok
    strict = _problem([math.inf, 1.0, 1.0, math.inf, 1.0, 1.0])
    report = verify(strict, free.trajectory)
    assert not report.ok
    assert any("v_max_horizontal_legs[1]" in failure for failure in report.failures)
    sampled = verify_sampled(strict, free.trajectory)
    assert any("v_max_horizontal_legs" in failure for failure in sampled.failures)
    assert verify(_problem(None), free.trajectory).ok  # without them, the same plan is fine


def test_stop_and_go_flies_every_leg_under_its_own_bound() -> None:
    problem = _problem(start_position=[-10.0, 0.0, -20.0])
    trajectory = stop_and_go(problem)
    report = verify(problem, trajectory)
    assert report.ok, report.failures
    speeds = _leg_speeds(trajectory, len(WAYPOINTS))
    assert np.all(speeds[np.isfinite(LANES)] <= CAP * (1 + 1e-6))
    assert speeds[3] > CAP  # the turn's own bound is the airframe's


# the same two lanes, reached by a climb of 15 m from the start: the leg into waypoint 0
CLIMB_START = [-20.0, 0.0, -5.0]
LEVEL = [math.inf, 0.2, 0.2, math.inf, 0.2, 0.2]  # |v_d| bound of the leg into each waypoint


def _leg_vertical_speeds(trajectory: object, n: int) -> np.ndarray:
    t = np.linspace(0.0, trajectory.duration, 4000)
    v = trajectory.sample(t).velocity
    leg = np.minimum(np.searchsorted(np.asarray(trajectory.waypoint_times), t, "left"), n - 1)
    fastest = np.zeros(n)
    np.maximum.at(fastest, leg, np.abs(v[:, 2]))
    return fastest


@pytest.mark.parametrize(
    ("legs", "field"),
    [
        ([0.2] * 5, "v_max_vertical_legs"),
        ([0.2, 0.2, -0.1, 0.2, 0.2, 0.2], "v_max_vertical_legs[2]"),
        ([0.0, 0.2, 0.2, 0.2, 0.2, 0.2], "v_max_vertical_legs[0]"),  # 0, but the leg climbs
    ],
)
def test_bad_vertical_leg_bounds_are_refused_with_the_field(legs: object, field: str) -> None:
    with pytest.raises(ProblemError) as error:
        _problem(None, v_max_vertical_legs=legs, start_position=CLIMB_START)
    assert error.value.field == field


def test_level_lanes_keep_their_altitude_after_a_climb() -> None:
    """Without a vertical bound of their own the minimum-time plan sheds the last of the climb
    to the first viewpoint in a dip along the lane; with one, the lanes stay level."""
    free = plan(_problem(start_position=CLIMB_START))
    assert free.verification.ok
    lanes = np.isfinite(LEVEL)
    assert _leg_vertical_speeds(free.trajectory, len(WAYPOINTS))[lanes].max() > 0.5
    level = plan(_problem(start_position=CLIMB_START, v_max_vertical_legs=LEVEL))
    assert level.verification.ok, level.verification.failures
    assert level.method.startswith("nlp")
    assert np.all(_leg_vertical_speeds(level.trajectory, len(WAYPOINTS))[lanes] <= 0.2 + 1e-6)
    assert _leg_vertical_speeds(level.trajectory, len(WAYPOINTS))[0] > 1.0  # the climb
    # the verifier holds the free plan to the level lanes' bound, knot and sample alike
    strict = _problem(start_position=CLIMB_START, v_max_vertical_legs=LEVEL)
    assert any("v_max_vertical_legs" in f for f in verify(strict, free.trajectory).failures)
    assert any("v_max_vertical_legs" in f for f in verify_sampled(strict, free.trajectory).failures)
    stop = stop_and_go(strict)  # level lanes are flown level rest to rest
    assert verify(strict, stop).ok
