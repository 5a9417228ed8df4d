"""PX4's multicopter control allocation in the simulator: sequential desaturation with
airmode off (``ControlAllocationSequentialDesaturation::mixAirmodeDisabled``)."""

from __future__ import annotations

import math

import pytest

from onboard.sim.att_rate_control import _PITCH, _ROLL, _YAW, allocate


def _torque(u: tuple[float, ...], column: tuple[float, ...]) -> float:
    """The normalised torque the outputs make about one axis (the mix column's direction)."""
    return sum(c * x for c, x in zip(column, u, strict=True)) / sum(c * c for c in column)


def test_unsaturated_outputs_are_the_plain_mix() -> None:
    u = allocate(0.5, (0.05, -0.03, 0.02))
    for i in range(4):
        expected = 0.5 + _ROLL[i] * 0.05 + _PITCH[i] * -0.03 + _YAW[i] * 0.02
        assert u[i] == pytest.approx(expected)


def test_near_full_thrust_keeps_pitch_and_gives_up_thrust() -> None:
    """Clipping at 0.95 collective would leave half the pitch torque; PX4 lowers the
    thrust instead, so the pitch torque is made in full."""
    u = allocate(0.95, (0.0, 0.2, 0.0))
    assert all(0.0 <= x <= 1.0 for x in u)
    assert _torque(u, _PITCH) == pytest.approx(0.2, abs=1e-9)
    assert sum(u) / 4.0 < 0.95
    assert max(u) == pytest.approx(1.0)


def test_thrust_is_never_raised_to_unsaturate_a_motor_at_idle() -> None:
    """Airmode off: a motor below zero costs roll torque, not extra thrust."""
    u = allocate(0.02, (0.2, 0.0, 0.0))
    assert all(0.0 <= x <= 1.0 for x in u)
    assert sum(u) / 4.0 <= 0.02 + 1e-9
    assert 0.0 < _torque(u, _ROLL) < 0.2


def test_yaw_gives_way_before_roll_and_pitch() -> None:
    u = allocate(0.9, (0.1, 0.0, 0.3))
    assert all(0.0 <= x <= 1.0 for x in u)
    assert _torque(u, _ROLL) == pytest.approx(0.1, abs=1e-9)
    assert _torque(u, _YAW) < 0.3
    assert math.isfinite(sum(u))
