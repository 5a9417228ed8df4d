"""PX4's hover-thrust estimator in the simulator (onboard.sim.hover_thrust).

PX4 v1.16 SITL, demo survey (its own log, hover_thrust_estimate): 0.567 at the end of the
3 m/s climb to the survey altitude, 0.503 eight seconds into level flight, 0.424 in the
1.3 m/s descent to land; SIH's true hover thrust is 0.49. The drag SIH puts on vertical
speed is what the filter takes for a different hover thrust. These tests fly the same
physics offline and check the filter's own rules.
"""

from __future__ import annotations

import pytest

from onboard.constants import GRAVITY as G
from onboard.sim.hover_thrust import HoverThrustEstimator
from onboard.sim.offline import hovering
from onboard.sim.params import PX4_PARAMETERS
from onboard.sim.physics import Multicopter, Setpoint
from onboard.sim.px4_control import PositionControl

PHYSICS_DT = 1.0 / 250.0
PX4_DEFAULTS = {name: value for name, (_, value) in PX4_PARAMETERS.items()}


def _fly(mc: Multicopter, seconds: float, vz: float, z0: float) -> float:
    """Climb (vz < 0) or hold at ``vz`` with the drag-compensating feed-forward the daemon
    sends; returns the setpoint's altitude (NED z) at the end."""
    z = z0
    for _ in range(round(seconds / PHYSICS_DT)):
        z += vz * PHYSICS_DT
        accel_z = mc.airframe.kdv / mc.airframe.mass * vz
        mc.step(Setpoint((0.0, 0.0, z), (0.0, 0.0, vz), (0.0, 0.0, accel_z)), 0.0, PHYSICS_DT, True)
    return z


def _unconverged(params: dict[str, float]) -> Multicopter:
    """In the air at 5 m, PX4 freshly armed: the estimate at MPC_THR_HOVER."""
    mc = hovering((0.0, 0.0, -5.0), params)
    mc.hover_thrust_estimator.reset()
    mc.position_control.hover_thrust = mc.hover_thrust_estimator.hover_thrust
    return mc


def test_the_estimate_learns_the_hover_thrust_and_is_valid_only_after_2_s() -> None:
    mc = _unconverged(PX4_DEFAULTS)
    hte = mc.hover_thrust_estimator
    true_hover = mc.airframe.hover_thrust
    assert hte.hover_thrust == pytest.approx(PX4_DEFAULTS["MPC_THR_HOVER"])
    _fly(mc, 1.0, 0.0, -5.0)
    # the variance is small within a second, the hysteresis holds it back for 2 s
    assert not hte.valid and mc.position_control.hover_thrust == pytest.approx(0.5)
    _fly(mc, 3.0, 0.0, -5.0)
    assert hte.valid
    assert hte.hover_thrust == pytest.approx(true_hover, abs=0.003)
    assert mc.position_control.hover_thrust == pytest.approx(hte.hover_thrust)


def test_a_climb_against_sih_drag_raises_the_estimate_and_level_flight_brings_it_back() -> None:
    mc = _unconverged(PX4_DEFAULTS)
    hte = mc.hover_thrust_estimator
    z = _fly(mc, 4.0, 0.0, -5.0)
    before = hte.hover_thrust
    z = _fly(mc, 11.0, -3.0, z)  # the demo's climb to the survey altitude
    climbed = hte.hover_thrust
    _fly(mc, 8.0, 0.0, z)
    levelled = hte.hover_thrust
    _fly(mc, 30.0, 0.0, z)
    assert climbed > before + 0.04, (before, climbed)  # PX4: 0.49 -> 0.567
    assert before < levelled < climbed, (before, levelled, climbed)
    assert hte.hover_thrust == pytest.approx(mc.airframe.hover_thrust, abs=0.01)


def test_without_vertical_drag_a_climb_leaves_the_estimate_where_it_was() -> None:
    mc = _unconverged({**PX4_DEFAULTS, "SIH_KDV": 0.0})
    hte = mc.hover_thrust_estimator
    z = _fly(mc, 4.0, 0.0, -5.0)
    before = hte.hover_thrust
    _fly(mc, 11.0, -3.0, z)
    assert hte.hover_thrust == pytest.approx(before, abs=0.005)


def test_mpc_use_hte_0_flies_on_mpc_thr_hover() -> None:
    mc = _unconverged({**PX4_DEFAULTS, "MPC_USE_HTE": 0, "MPC_THR_HOVER": 0.55})
    _fly(mc, 6.0, 0.0, -5.0)
    assert mc.hover_thrust_estimator.valid  # it still runs, as PX4's module does
    assert mc.position_control.hover_thrust == pytest.approx(0.55)


def test_disarming_resets_the_estimate_to_mpc_thr_hover() -> None:
    mc = hovering((0.0, 0.0, -5.0), PX4_DEFAULTS)
    mc.hover_thrust_estimator.ekf.hover_thrust = 0.6
    mc.position_control.hover_thrust = 0.6
    mc.step(None, 0.0, PHYSICS_DT, False)
    assert mc.hover_thrust_estimator.hover_thrust == pytest.approx(0.5)
    assert not mc.hover_thrust_estimator.valid
    # and the next takeoff starts from it, as mc_pos_control does while not flying
    assert mc.position_control.hover_thrust == pytest.approx(0.5)


def test_a_new_estimate_moves_the_integrator_so_the_thrust_does_not_jump() -> None:
    """PositionControl::updateHoverThrust: same inputs, same vertical thrust after."""
    pc = PositionControl(PX4_DEFAULTS, 0.5)
    inputs = ((1.0, 2.0, -10.0), (1.0, 0.0, -0.5), (0.5, 0.0, -1.0), (0.8, 2.1, -9.6))
    for _ in range(50):
        before = pc.update(*inputs, (0.9, 0.1, -0.4), PHYSICS_DT)
    pc.update_hover_thrust(0.58)
    after = pc.update(*inputs, (0.9, 0.1, -0.4), 1e-9)
    assert after[2] == pytest.approx(before[2], rel=1e-3)
    assert pc.hover_thrust == 0.58


def test_the_filter_rejects_an_outlier_beyond_its_gate() -> None:
    hte = HoverThrustEstimator(PX4_DEFAULTS)
    hte.converged_at(0.49)
    for _ in range(200):  # a steady hover: the learnt noise shrinks to its floor
        hte.step(1.0 / 125.0, True, 0.0, 0.49, 0.0, 0.0)
    settled = hte.hover_thrust
    hte.step(1.0 / 125.0, True, 10.0 * G, 0.49, 0.0, 0.0)  # a bump on landing, 10 g
    assert hte.hover_thrust == settled
    assert hte.ekf.innov_test_ratio > 1.0
