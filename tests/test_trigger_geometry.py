"""The trigger's geometry and its decision rule, with numbers worked by hand."""

from __future__ import annotations

import math

import pytest

from onboard.vehicle import trigger_geometry as geo
from onboard.vehicle.camera import (
    MAX_LATE_S,
    Decision,
    PlannedViewpoint,
    Sample,
    TriggerRules,
    Window,
    decide,
    planned_viewpoints,
    trigger_window,
)

# -- the lane frame ----------------------------------------------------------------------


def test_lane_frame_is_unit_and_across_points_right_of_travel() -> None:
    north = geo.lane_frame((10.0, 0.0, -20.0), (5.0, 0.0, 0.0))
    assert north.along == (1.0, 0.0, 0.0)
    assert north.across == pytest.approx((0.0, 1.0, 0.0))  # north-bound: right is east
    west = geo.lane_frame((0.0, 0.0, 0.0), (0.0, -3.0, 0.0))
    assert west.across == pytest.approx((1.0, 0.0, 0.0))  # west-bound: right is north
    diagonal = geo.lane_frame((0.0, 0.0, 0.0), (3.0, 4.0, 0.0))
    assert diagonal.along == pytest.approx((0.6, 0.8, 0.0))
    assert diagonal.across == pytest.approx((-0.8, 0.6, 0.0))
    climbing = geo.lane_frame((0.0, 0.0, 0.0), (3.0, 0.0, -4.0))
    assert climbing.along == pytest.approx((0.6, 0.0, -0.8))
    assert climbing.across == pytest.approx((0.0, 1.0, 0.0))  # stays horizontal
    with pytest.raises(ValueError, match="direction: must not be zero"):
        geo.lane_frame((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="viewpoint"):
        geo.lane_frame((0.0, math.nan, 0.0), (1.0, 0.0, 0.0))


def test_offsets_along_and_across() -> None:
    frame = geo.lane_frame((10.0, 5.0, -20.0), (0.0, 2.0, 0.0))  # east-bound
    # 0.3 m short of the viewpoint (west of it), 0.4 m south of the lane (right of east-bound)
    along, across = geo.lane_offsets(frame, (9.6, 4.7, -20.5))
    assert along == pytest.approx(-0.3)
    assert across == pytest.approx(0.4)
    diagonal = geo.lane_frame((0.0, 0.0, 0.0), (3.0, 4.0, 0.0))
    along, across = geo.lane_offsets(diagonal, (3.0, 4.0, 0.0))
    assert (along, across) == pytest.approx((5.0, 0.0))
    along, across = geo.lane_offsets(diagonal, (-4.0, 3.0, 0.0))
    assert (along, across) == pytest.approx((0.0, 5.0))


# -- crossing and closest approach -------------------------------------------------------


def test_crossing_time_from_a_sample_before_and_after_the_plane() -> None:
    frame = geo.lane_frame((10.0, 0.0, -20.0), (1.0, 0.0, 0.0))
    # 2 m before the plane at 5 m/s north (and drifting east, which does not matter).
    assert geo.crossing_time(frame, (8.0, 3.0, -20.0), (5.0, 1.0, 0.0), 100.0) == pytest.approx(
        100.4
    )
    # 0.1 m past it: crossed 0.02 s before the sample.
    assert geo.crossing_time(frame, (10.1, 0.0, -20.0), (5.0, 0.0, 0.0), 100.0) == pytest.approx(
        99.98
    )
    # On a diagonal: 5 m to go along it at 5 m/s along it.
    diagonal = geo.lane_frame((3.0, 4.0, 0.0), (3.0, 4.0, 0.0))
    assert geo.crossing_time(diagonal, (0.0, 0.0, 0.0), (3.0, 4.0, 0.0), 0.0) == pytest.approx(1.0)
    # Not closing: hovering, moving away, or too slowly to say.
    assert geo.crossing_time(frame, (8.0, 0.0, -20.0), (0.0, 0.0, 0.0), 0.0) is None
    assert geo.crossing_time(frame, (8.0, 0.0, -20.0), (-1.0, 0.0, 0.0), 0.0) is None
    assert geo.crossing_time(frame, (8.0, 0.0, -20.0), (0.01, 0.0, 0.0), 0.0) is None


def test_crossing_within_a_tenth_of_a_metre_at_50_hz_and_5_m_s() -> None:
    """Braking at 3 m/s^2 through the plane: the prediction from the last sample before the
    crossing (at most one 50 Hz period old) puts the vehicle within 0.1 m of the plane."""
    frame = geo.lane_frame((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    decel, v0 = 3.0, 5.0

    def truth(t: float) -> tuple[float, float]:  # position, speed; the plane is at t = 0
        return v0 * t - 0.5 * decel * t * t, v0 - decel * t

    worst = 0.0
    for phase in range(20):  # every phase of the sample grid against the crossing
        t_sample = -0.02 + phase * 0.001
        x, v = truth(t_sample)
        t_cross = geo.crossing_time(frame, (x, 0.0, 0.0), (v, 0.0, 0.0), t_sample)
        assert t_cross is not None
        worst = max(worst, abs(truth(t_cross)[0]))
    assert worst < 0.01  # a centimetre: a dt^2/2 at 3 m/s^2 over 20 ms is 0.6 mm per period


def test_closest_approach_time() -> None:
    vp = (10.0, 0.0, -20.0)
    # Passing 1 m east of the viewpoint at 2 m/s north, 4 m before it: nearest in 2 s.
    assert geo.closest_approach_time(vp, (6.0, 1.0, -20.0), (2.0, 0.0, 0.0), 5.0) == pytest.approx(
        7.0
    )
    # Moving away, or hovering: nearest now.
    assert geo.closest_approach_time(vp, (12.0, 0.0, -20.0), (1.0, 0.0, 0.0), 5.0) == 5.0
    assert geo.closest_approach_time(vp, (12.0, 0.0, -20.0), (0.0, 0.0, 0.0), 5.0) == 5.0


# -- the decision rule -------------------------------------------------------------------

RULES = TriggerRules(latency_s=0.05, link_latency_s=0.0, tracking_lag_s=0.25)


def _viewpoint(velocity: tuple[float, float, float] = (5.0, 0.0, 0.0)) -> PlannedViewpoint:
    position = (10.0, 0.0, -20.0)
    direction = velocity if any(velocity) else (1.0, 0.0, 0.0)
    return PlannedViewpoint(0, 2.0, position, velocity, geo.lane_frame(position, direction))


def _window(origin: float = 100.0) -> Window:
    return trigger_window(origin, 2.0, RULES.tracking_lag_s, RULES)


def test_window_is_planned_time_plus_lag() -> None:
    window = _window()
    assert window.fallback_at == pytest.approx(102.2)  # 100 + 2 + 0.25 - 0.05
    assert window.open_at == pytest.approx(100.75)  # expected 102.25 - 1.5
    assert window.close_at == pytest.approx(103.75)


def test_fires_at_the_predicted_crossing_minus_the_latency() -> None:
    vp, window = _viewpoint(), _window()
    # 1 m before the plane at 5 m/s, measured at 102.0: crossing at 102.2, fire at 102.15.
    sample = Sample((9.0, 0.3, -20.0), (5.0, 0.0, 0.0), 102.0)
    assert decide(vp, sample, 102.0, window, RULES) == Decision("wait", until=pytest.approx(102.15))
    assert decide(vp, sample, 102.15, window, RULES).method == "crossing"


def test_before_the_window_opens_nothing_counts() -> None:
    vp, window = _viewpoint(), _window()
    sample = Sample((9.9, 0.0, -20.0), (5.0, 0.0, 0.0), 100.0)
    assert decide(vp, sample, 100.0, window, RULES) == Decision("wait", until=window.open_at)


def test_just_past_the_plane_fires_far_past_is_missed() -> None:
    vp, window = _viewpoint(), _window()
    # At 102.0 the exposure would be at 10.2 + 0.25: 0.45 m past, within the 0.5 m.
    within = Sample((10.2, 0.0, -20.0), (5.0, 0.0, 0.0), 102.0)
    assert decide(vp, within, 102.0, window, RULES).method == "crossing"
    # After a 2 s freeze: 10 m past the plane.
    frozen = Sample((19.75, 0.0, -20.0), (5.0, 0.0, 0.0), 104.0)
    missed = decide(vp, frozen, 104.0, window, RULES)
    assert missed.action == "missed" and "passed the viewpoint's plane 10.00 m" in missed.reason


def test_fallback_at_planned_time_plus_lag_when_nothing_predicts_a_crossing() -> None:
    vp, window = _viewpoint(), _window()
    # Stuck 3 m short (hovering): wait for the fallback instant, then fire by time.
    stuck = Sample((7.0, 0.0, -20.0), (0.0, 0.0, 0.0), 101.0)
    assert decide(vp, stuck, 101.0, window, RULES) == Decision("wait", until=window.fallback_at)
    fired = decide(vp, stuck, window.fallback_at, window, RULES)
    assert fired.method == "planned_time" and "3.00 m before the plane" in fired.reason
    # The same with no telemetry at all.
    assert decide(vp, None, window.fallback_at, window, RULES, "telemetry 0.40 s old") == Decision(
        "fire", "planned_time", reason="telemetry 0.40 s old"
    )
    # But never late: the fallback instant passed while the daemon was frozen.
    late = decide(vp, None, window.fallback_at + MAX_LATE_S + 0.05, window, RULES, "stale")
    assert late.action == "missed" and "passed 0.15 s ago" in late.reason


def test_a_crossing_beyond_the_window_is_not_waited_for() -> None:
    vp, window = _viewpoint(), _window()
    # Creeping at 0.1 m/s, 3 m short: crossing 30 s away, far past close_at.
    creeping = Sample((7.0, 0.0, -20.0), (0.1, 0.0, 0.0), 102.2)
    assert decide(vp, creeping, 102.2, window, RULES).method == "planned_time"
    # Long after the window: missed, it says how far short.
    missed = decide(vp, creeping, window.close_at + 0.01, window, RULES)
    assert missed.action == "missed" and "no crossing within 1.5 s" in missed.reason


def test_stopped_just_short_of_the_plane_is_its_closest_approach() -> None:
    vp, window = _viewpoint(), _window()
    short = Sample((9.7, 0.0, -20.0), (0.0, 0.0, 0.0), 102.5)
    decision = decide(vp, short, 102.5, window, RULES)
    assert decision.method == "closest_approach" and "halted 0.30 m before" in decision.reason


def test_overshooting_a_turn_is_not_a_crossing() -> None:
    """The first viewpoint of a lane flown south (x = 10), entered from a lane flown north
    whose last viewpoint was short of it (x = 9): leaving that lane the vehicle is beyond
    the new plane in the new lane's sense, moving the other way. Not a passage: wait."""
    position = (10.0, 0.0, -20.0)
    vp = PlannedViewpoint(0, 2.0, position, (-5.0, 0.0, 0.0), geo.lane_frame(position, (-1, 0, 0)))
    window = _window()
    leaving = Sample((9.2, -4.0, -20.0), (3.0, 2.0, 0.0), 101.0)
    assert geo.lane_offsets(vp.frame, leaving.position_ned)[0] == pytest.approx(0.8)
    assert decide(vp, leaving, 101.0, window, RULES) == Decision("wait", until=window.fallback_at)
    # Turned: now coming south 1 m beyond it at 4 m/s: the crossing is 0.25 s ahead.
    turned = Sample((11.0, 0.2, -20.0), (-4.0, 0.0, 0.0), 101.5)
    assert decide(vp, turned, 101.5, window, RULES) == Decision("wait", until=pytest.approx(101.7))


def test_a_stop_fires_at_the_closest_approach() -> None:
    vp, window = _viewpoint((0.0, 0.0, 0.0)), _window()
    assert vp.stop
    # Closing at 1 m/s, 0.5 m east of the line: nearest at x = 10 in 1 s (exposure there).
    approaching = Sample((9.0, 0.5, -20.0), (1.0, 0.0, 0.0), 102.0)
    wait = decide(vp, approaching, 102.0, window, RULES)
    assert wait.action == "wait" and wait.until == pytest.approx(102.95)
    fired = decide(vp, approaching, 102.95, window, RULES)
    assert fired.method == "closest_approach"
    # Hovering 0.2 m off the viewpoint: nearest now.
    hovering = Sample((10.2, 0.0, -20.0), (0.0, 0.0, 0.0), 101.0)
    assert decide(vp, hovering, 101.0, window, RULES).method == "closest_approach"
    # Carried 0.6 m past it, 0.35 m off the line, still moving away (PX4 braking late at
    # the last stop; 0.78 m at the exposure, 0.05 s on): it will be no nearer, so now,
    # not at the planned time further off.
    overshooting = Sample((10.6, 0.35, -20.0), (2.0, 0.0, 0.0), 101.0)
    passed = decide(vp, overshooting, 101.0, window, RULES)
    assert passed.method == "closest_approach" and "passed 0.78 m" in passed.reason
    # Passing 3 m off it before its time (a turn): not the stop; wait for the fallback.
    passing = Sample((10.0, 3.0, -20.0), (2.0, 0.0, 0.0), 101.0)
    assert decide(vp, passing, 101.0, window, RULES) == Decision("wait", until=window.fallback_at)
    # Moving away 4 m off it after a freeze: missed.
    gone = decide(vp, Sample((14.0, 0.0, -20.0), (2.0, 0.0, 0.0), 103.0), 103.0, window, RULES)
    assert gone.action == "missed"


def test_rules_refuse_out_of_range_settings() -> None:
    with pytest.raises(ValueError, match="latency_s"):
        TriggerRules(latency_s=-0.1)
    with pytest.raises(ValueError, match="crossing_window_s"):
        TriggerRules(crossing_window_s=0.0)
    with pytest.raises(ValueError, match="miss_tolerance_m"):
        TriggerRules(miss_tolerance_m=math.nan)


# -- viewpoints from a plan ----------------------------------------------------------------


class _Sample:
    def __init__(self, position: tuple[float, ...], velocity: tuple[float, ...]) -> None:
        self.position, self.velocity, self.acceleration = position, velocity, (0.0, 0.0, 0.0)


class _StopAtTheEnd:
    """North at 2 m/s for 5 s, braking to rest at x = 10 at t = 6 (linear deceleration)."""

    def sample(self, t: float) -> _Sample:
        if t <= 5.0:
            return _Sample((2.0 * t, 0.0, -20.0), (2.0, 0.0, 0.0))
        dt = min(t, 6.0) - 5.0
        return _Sample((10.0 + 2.0 * dt - dt * dt, 0.0, -20.0), (2.0 - 2.0 * dt, 0.0, 0.0))


def test_planned_viewpoints_take_the_plan_direction_or_the_approach_at_a_stop() -> None:
    vps = planned_viewpoints(_StopAtTheEnd(), [2.0, 6.0], [(4.0, 0.5, -20.0), (11.0, 0.0, -20.0)])
    assert [vp.stop for vp in vps] == [False, True]
    assert vps[0].position_ned == (4.0, 0.5, -20.0)  # the survey's viewpoint, not the plan's
    assert vps[0].frame.along == pytest.approx((1.0, 0.0, 0.0))
    assert vps[1].velocity_ned == (0.0, 0.0, 0.0)
    assert vps[1].frame.along == pytest.approx((1.0, 0.0, 0.0))  # the way it came in
    with pytest.raises(ValueError, match=r"viewpoint_times\[1\]"):
        planned_viewpoints(_StopAtTheEnd(), [2.0, 1.0])
    with pytest.raises(ValueError, match="positions_ned: 1 positions for 2"):
        planned_viewpoints(_StopAtTheEnd(), [1.0, 2.0], [(0.0, 0.0, 0.0)])
