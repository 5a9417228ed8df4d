"""The flight predictor in the planning loop: passages found where the camera fires, and
viewpoints that would blur re-planned slower (onboard/prediction.py)."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from onboard.mission.planner import PlanningJob, run_planning_job
from onboard.planning.pipeline import plan
from onboard.planning.problem import make_problem
from onboard.prediction import (
    LANE_VERTICAL_M_S,
    lane_legs,
    plan_flyable,
    predict_passages,
    setpoint_stream,
)
from onboard.sim.predict import predict_flight
from onboard.vehicles import VehicleProfile

SIH = VehicleProfile(
    name="px4-sih-quadx",
    model="test",
    mass_kg=1.0,
    max_specific_thrust_n_per_kg=20.0,
    drag_per_s=1.0,
    tilt_max_deg=45.0,
    v_max_horizontal=12.0,
    v_max_up=3.0,
    v_max_down=1.5,
)
V_BLUR = 4.0
LANE = [[10.0 * i, 0.0, -20.0] for i in range(1, 8)]  # 7 viewpoints 10 m apart, north


def _sih_problem(waypoints: object, v_blur: object, start: object | None = None) -> object:
    """The waypoints under the planner's SIH airframe (16 N/kg, 35 deg, drag 1 /s)."""
    return make_problem(
        waypoints,
        u_max=16.0,
        v_max=10.0,
        v_blur=v_blur,
        start_position=start,
        drag_per_s=1.0,
        tilt_max_deg=35.0,
        v_max_horizontal=12.0,
        v_max_up=3.0,
        v_max_down=1.5,
    )


def _lane_problem(v_blur: float | list[float] | None = V_BLUR) -> object:
    return _sih_problem(LANE, v_blur, start=[0.0, 0.0, -20.0])


def test_setpoint_stream_is_the_streamers_50_hz_then_holds_the_end() -> None:
    trajectory = plan(_lane_problem()).trajectory
    t, position, velocity, acceleration = setpoint_stream(trajectory)
    assert np.allclose(np.diff(t), 0.02)
    assert t[-1] >= trajectory.duration + 2.9
    mid = len(t) // 3
    sample = trajectory.sample(t[mid])
    assert np.allclose(position[mid], sample.position) and np.allclose(
        velocity[mid], sample.velocity
    )
    # the acceleration is the thrust acceleration u + g: hovering (u = -g) at the end, 0
    assert np.allclose(acceleration[-1], 0.0, atol=1e-6)
    assert np.allclose(acceleration[mid], sample.acceleration)
    assert np.allclose(velocity[-1], 0.0)


def test_passages_are_where_the_predicted_path_crosses_each_viewpoints_plane() -> None:
    trajectory = plan(_lane_problem()).trajectory
    problem = _lane_problem()
    passages = predict_passages(trajectory, problem.waypoints, SIH.px4_params())
    # independently: the predicted flight, and where its north coordinate passes each viewpoint
    t, position, velocity, acceleration = setpoint_stream(trajectory)
    flown = predict_flight(t, position, velocity, acceleration, params=SIH.px4_params())
    for i, viewpoint in enumerate(LANE[:-1]):
        assert passages.by_crossing[i]
        k = int(np.flatnonzero(flown.position[:, 0] >= viewpoint[0])[0])
        speed = np.linalg.norm(flown.velocity[k])
        assert passages.speed_m_s[i] == pytest.approx(speed, abs=0.15)
        assert abs(passages.along_m[i]) < 1e-6  # on the plane, by construction
        assert passages.time_s[i] == pytest.approx(t[k], abs=0.021)
    # the last one is a stop, which PX4 brakes into late: the picture is on the way through
    assert not passages.by_crossing[-1]
    distance = np.linalg.norm(flown.position - np.asarray(LANE[-1]), axis=1)
    first_pass = int(np.flatnonzero((np.diff(distance) > 0.0) & (distance[:-1] <= 1.0))[0])
    assert passages.speed_m_s[-1] == pytest.approx(np.linalg.norm(flown.velocity[first_pass]))
    assert 0.0 < passages.tracking_error_rms_m <= passages.tracking_error_max_m < 2.0


def test_a_plan_at_the_blur_speed_passes_faster_and_the_loop_brings_it_under() -> None:
    problem = _lane_problem()
    plain = plan(problem)
    before = predict_passages(plain.trajectory, problem.waypoints, SIH.px4_params())
    assert before.speed_m_s[:-1].max() > V_BLUR  # PX4's loops smooth the plan's dips
    flyable = plan_flyable(problem, params=SIH.px4_params(), target_fraction=0.95, speed_cap=False)
    assert flyable.replans >= 1 and flyable.blur_ok
    assert np.all(flyable.prediction.speed_m_s <= V_BLUR)
    assert flyable.plan.verification.ok
    # only what had to be slowed was: bounds never above the camera's, the plan slower
    assert np.all(flyable.v_blur_bounds <= V_BLUR + 1e-12)
    assert flyable.plan.duration_s > plain.duration_s


def test_dense_viewpoints_are_slowed_one_by_one_without_a_speed_cap() -> None:
    """9 m apart at 5 m/s, as the demo survey: lowering single bounds suffices."""
    lane = [[9.0 * i, 0.0, -20.0] for i in range(1, 9)]
    problem = _sih_problem(lane, 5.0, start=[0.0, 0.0, -20.0])
    flyable = plan_flyable(problem, params=SIH.px4_params(), speed_cap=False)
    assert flyable.blur_ok and flyable.horizontal_cap is None and flyable.replans >= 1
    assert np.all(flyable.prediction.speed_m_s <= 5.0)
    assert flyable.v_blur_bounds[:-1].min() < 5.0  # the viewpoints that needed it


def test_by_default_lanes_are_capped_just_under_the_blur_speed() -> None:
    """The cap PX4 tracks best: a constant lane speed, no dips at the viewpoints; it is a
    bound per leg, on the legs between the viewpoints of a lane."""
    flyable = plan_flyable(_lane_problem(), params=SIH.px4_params(), target_fraction=0.9)
    assert flyable.horizontal_cap == pytest.approx(0.9 * V_BLUR) and flyable.blur_ok
    legs = flyable.plan.problem.v_max_horizontal_legs
    assert legs is not None and np.all(legs[1:] == pytest.approx(0.9 * V_BLUR))
    assert flyable.plan.problem.v_max_horizontal == 12.0  # the airframe's, untouched
    vertical = flyable.plan.problem.v_max_vertical_legs  # the lane is level: flown level
    assert vertical is not None and np.all(vertical[1:] == LANE_VERTICAL_M_S)
    first = flyable.plan.trajectory.waypoint_times[0]
    samples = flyable.plan.trajectory.sample(np.linspace(first, flyable.plan.duration_s, 500))
    assert np.hypot(samples.velocity[:, 0], samples.velocity[:, 1]).max() <= 0.9 * V_BLUR + 1e-6
    assert np.all(flyable.prediction.speed_m_s <= V_BLUR)


def test_lanes_are_the_legs_flown_straight_on_and_the_rest_transits() -> None:
    corners = ((0, 0), (10, 0), (20, 0), (20, 20), (10, 20), (0, 20), (0, 40), (10, 40))
    turn = [[float(n), float(e), -20.0] for n, e in corners]
    problem = make_problem(turn, u_max=16.0, v_max=10.0, start_position=[-30.0, 0.0, -10.0])
    # the leg from the start and the two turns are transits; so is a lane of only two
    # viewpoints (its one leg is straight on with nothing): the prediction still guards it
    assert lane_legs(problem).tolist() == [False, True, True, False, True, True, False, False]


def test_a_lane_entered_too_fast_after_a_sprinted_transit_caps_that_transit() -> None:
    """PX4 carries a transit's speed into the lane: the transit is capped lower, not the
    lane's first viewpoint dipped deeper (which PX4 smooths over)."""
    lanes = [[10.0 * i, 0.0, -20.0] for i in range(4)] + [
        [10.0 * i, 30.0, -20.0] for i in range(3, -1, -1)
    ]
    problem = _sih_problem(lanes, V_BLUR)
    first = plan_flyable(problem, params=SIH.px4_params(), target_fraction=0.9, max_replans=0)
    assert first.leg_bounds is not None and not np.isfinite(first.leg_bounds[4])
    assert first.prediction.speed_m_s[4] > 0.9 * V_BLUR  # the sprint carried into lane 2
    flyable = plan_flyable(problem, params=SIH.px4_params(), target_fraction=0.9)
    assert flyable.replans >= 1 and flyable.blur_ok
    assert 0.9 * V_BLUR - 1e-9 <= flyable.leg_bounds[4] < 12.0  # the transit, capped
    assert flyable.v_blur_bounds[4] == pytest.approx(V_BLUR)  # its viewpoint left alone
    assert np.all(flyable.prediction.speed_m_s <= V_BLUR)
    assert flyable.plan.verification.ok


def test_without_a_blur_bound_nothing_is_replanned() -> None:
    flyable = plan_flyable(_lane_problem(v_blur=None), params=SIH.px4_params())
    assert flyable.replans == 0 and flyable.v_blur_bounds is None and flyable.blur_ok


def _lane_job(v_blur: float = V_BLUR) -> PlanningJob:
    """The daemon's job for :data:`LANE` on the SIH airframe, with the flight prediction."""
    return PlanningJob(
        waypoints_ned=LANE,
        start_position_ned=[0.0, 0.0, -20.0],
        u_max=16.0,
        v_max=10.0,
        v_max_up=3.0,
        v_max_down=1.5,
        v_blur=v_blur,
        switching_points=3,
        min_thrust_up=0.0,
        time_limit_s=60.0,
        drag_per_s=1.0,
        tilt_max_deg=35.0,
        v_max_horizontal=12.0,
        predictor_params=SIH.px4_params(),
    )


def test_the_planning_job_carries_the_prediction_in_plan_json() -> None:
    job = _lane_job()
    encoded = run_planning_job(job)
    prediction = encoded["prediction"]
    assert prediction["replans"] >= 1 and prediction["blur_ok"] is True
    assert len(prediction["viewpoints"]) == len(LANE)
    assert all(v["speed_m_s"] <= V_BLUR for v in prediction["viewpoints"])
    assert {v["fired_by"] for v in prediction["viewpoints"]} == {"crossing", "closest_approach"}
    # the plan says what it was slowed with: lower bounds, or the horizontal cap at the end
    bounds = encoded["problem"]["v_blur"]
    cap = prediction["horizontal_speed_cap_m_s"]
    assert cap == pytest.approx(job.passage_speed_target * V_BLUR)  # speed_cap, the default
    # the lanes' cap is a bound per leg (the leg from the start is a transit)
    legs = [v["leg_speed_bound_m_s"] for v in prediction["viewpoints"]]
    assert legs[1:] == pytest.approx([cap] * (len(LANE) - 1))
    assert legs[0] is None or legs[0] >= cap
    assert isinstance(bounds, (list, float))
    # without predictor parameters: the plan alone, as before
    plain = run_planning_job(PlanningJob(**{**job.__dict__, "predictor_params": None}))
    assert "prediction" not in plain and plain["duration_s"] < encoded["duration_s"]


def test_the_profile_in_px4_parameter_names() -> None:
    params = SIH.px4_params()
    assert params["SIH_T_MAX"] == pytest.approx(5.0)  # 4 x 5 N on 1 kg = 20 N/kg
    assert params["SIH_KDV"] == pytest.approx(1.0)
    assert params["MPC_TILTMAX_AIR"] == 45.0 and params["MPC_XY_VEL_MAX"] == 12.0
    assert (params["MPC_Z_VEL_MAX_UP"], params["MPC_Z_VEL_MAX_DN"]) == (3.0, 1.5)


def test_an_area_smaller_than_one_picture_is_planned_by_the_daemons_job() -> None:
    """A 2 m x 2 m area is one picture: accepted, it must plan (it failed in the worker with
    "needs at least 2 distinct waypoints" after the request had been accepted)."""
    from onboard.cameras import load_camera_library
    from onboard.config import config_from_dict
    from onboard.mission.flight import planning_job
    from onboard.mission.request import decode_request, task_for_request

    config = config_from_dict({})
    request = decode_request(
        '{"area_ned": [[30, 30], [32, 30], [32, 32], [30, 32]], "altitude_m": 40,'
        ' "camera": "dji-mavic3e-wide", "shutter_s": 0.001}'
    )
    task = task_for_request(request, config, load_camera_library())
    assert task.grid.n_viewpoints == 1
    encoded = run_planning_job(planning_job(config, task, (0.0, 0.0, -10.0)))
    assert encoded["verification"]["ok"] and encoded["method"].startswith("nlp")
    assert encoded["waypoint_times_s"][-1] == pytest.approx(encoded["duration_s"])
    assert len(encoded["prediction"]["viewpoints"]) == 1


def test_past_the_time_limit_a_plan_within_the_target_is_not_re_planned() -> None:
    """The daemon kills its planner worker at the limit: re-plans after it (each given
    0.1 s, then a fallback, a prediction and a verification) made the worker miss it, and a
    survey that had a flyable plan was rejected as "planner exceeded its time limit"."""
    from onboard.prediction import _Attempts, _next_bounds, _tighten

    problem = _lane_problem()
    camera = np.full(len(LANE), V_BLUR)
    target = 0.84 * camera
    now = time.perf_counter()
    untimed = _Attempts(problem.waypoints, SIH.px4_params(), target, now, None)
    # bounds and legs far under the target: every passage within it, and room to relax
    slow = 0.5 * camera
    legs = np.full(len(LANE), 2.5)
    best = untimed(replace(problem, v_blur=slow, v_max_horizontal_legs=legs), slow, 0, None)
    assert best.blur_ok  # within the target
    transits = ~lane_legs(problem)
    assert _next_bounds(best, None, target, camera, transits, None) is not None  # relaxable
    expired = _Attempts(problem.waypoints, SIH.px4_params(), target, now - 100.0, 1.0)
    kept, replans = _tighten(expired, problem, best, target, camera, None, 3)
    assert replans == 0 and kept is best
    # with time left the same plan is relaxed (the loop is otherwise unchanged)
    _, replans = _tighten(untimed, problem, best, target, camera, None, 1)
    assert replans == 1


def test_a_blur_speed_beyond_the_airframe_leaves_a_plan_json_that_decodes() -> None:
    """1/100 000 s at 2 cm/px is v_blur = 2000 m/s: the lanes' cap (0.84 of it) binds nothing,
    and as a leg bound of 1680 m/s it made PLAN.json's echo one ``onboard plan`` refuses."""
    from onboard.planning.planfile import problem_from_json

    encoded = run_planning_job(_lane_job(v_blur=2000.0))
    assert encoded["verification"]["ok"] and encoded["prediction"]["blur_ok"]
    echo = problem_from_json(encoded["problem"])
    assert echo.v_max_horizontal_legs is not None
    assert np.all(echo.v_max_horizontal_legs[lane_legs(echo)] == 12.0)  # the airframe's reach


def test_a_survey_of_one_viewpoint_approaches_it_at_the_lanes_speed() -> None:
    """The plan stops at the one viewpoint; PX4 brakes late and the camera fires as the
    vehicle passes it. From a sprint that pass was 4.97 m/s in the model (4.28 flown in the
    simulator) against a v_blur of 1.90, while the prediction's closest approach, after
    the overshoot had settled, said 0.12."""
    viewpoint = np.array([11.0, 11.0, -8.0])
    v_blur = 1.9
    problem = _sih_problem([viewpoint.tolist()], v_blur, start=[0.0, 0.0, -5.0])
    assert lane_legs(problem).tolist() == [True]
    flyable = plan_flyable(problem, params=SIH.px4_params(), target_fraction=0.84)
    assert flyable.plan.verification.ok and flyable.blur_ok
    legs = flyable.plan.problem.v_max_horizontal_legs
    assert legs is not None and legs[0] == pytest.approx(0.84 * v_blur)
    t, position, velocity, acceleration = setpoint_stream(flyable.plan.trajectory)
    flown = predict_flight(
        t, position, velocity, acceleration, params=SIH.px4_params(), start_position=position[0]
    )
    distance = np.linalg.norm(flown.position - viewpoint, axis=1)
    first_pass = int(np.flatnonzero((np.diff(distance) > 0.0) & (distance[:-1] < 0.5))[0])
    assert np.linalg.norm(flown.velocity[first_pass]) <= v_blur


def test_a_plan_leaves_its_flight_prediction_time_within_the_limit(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The prediction runs after the plan within the same limit: a plan given all that was
    left (50 s for 4028 viewpoints) left its 7.3 s prediction past the worker's limit."""
    import onboard.prediction as prediction
    from onboard.planning.pipeline import Plan
    from onboard.planning.problem import PlanningProblem

    given: list[float | None] = []

    def recorded(problem: PlanningProblem, *, time_limit_s: float | None = None) -> Plan:
        given.append(time_limit_s)
        return plan(problem, time_limit_s=time_limit_s)  # the real solve, its limit noted

    monkeypatch.setattr(prediction, "plan", recorded)
    started = time.perf_counter()
    flyable = plan_flyable(_lane_problem(), params=SIH.px4_params(), time_limit_s=30.0)
    assert flyable.plan.verification.ok
    first = given[0]
    assert first is not None and all(limit is not None for limit in given)
    assert first <= prediction.PLAN_SHARE_OF_TIME_LEFT * 30.0
    assert first >= prediction.PLAN_SHARE_OF_TIME_LEFT * (30.0 - (time.perf_counter() - started))


def test_a_stop_overshot_is_predicted_at_the_pass_the_camera_fires_on() -> None:
    """The plan sprints to a single viewpoint and stops there; PX4 brakes late, passes it
    and comes back. The camera fires on the pass (``camera._decide_stop``), so the predicted
    picture is there, at the pass's speed, not at the nearest point after the overshoot
    settled (which said 0.12 m/s where the pass was 4.97 in the model)."""
    viewpoint = np.array([11.0, 11.0, -8.0])
    problem = _sih_problem([viewpoint.tolist()], 1.9, start=[0.0, 0.0, -5.0])
    trajectory = plan(problem).trajectory  # uncapped: the sprint plan_flyable no longer flies
    passages = predict_passages(trajectory, problem.waypoints, SIH.px4_params())
    t, position, velocity, acceleration = setpoint_stream(trajectory)
    flown = predict_flight(
        t, position, velocity, acceleration, params=SIH.px4_params(), start_position=position[0]
    )
    distance = np.linalg.norm(flown.position - viewpoint, axis=1)
    speed = np.linalg.norm(flown.velocity, axis=1)
    first_pass = int(np.flatnonzero((np.diff(distance) > 0.0) & (distance[:-1] <= 1.0))[0])
    nearest = int(np.argmin(distance))
    assert nearest > first_pass and speed[nearest] < 1.0  # it came back, slowly
    assert not passages.by_crossing[0]
    assert passages.time_s[0] == pytest.approx(t[first_pass])
    assert passages.speed_m_s[0] == pytest.approx(speed[first_pass])
    assert passages.speed_m_s[0] > 1.9  # the picture blurs: what plan_flyable must see
