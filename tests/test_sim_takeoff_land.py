"""PX4 v1.16's smooth takeoff (onboard.sim.takeoff and TAKEOFF mode) and the last metre of
its landing in the simulator.

Reference: PX4 v1.16 SITL (SIH quad-X, defaults), arm then TAKEOFF to 20 m, its own log:
``takeoff_status`` spoolup at arming, rampup 1.0 s later, flight 4.0 s after arming; the
ground truth leaves the ground 4.0 s after arming; the trajectory climbs at MPC_TKO_SPEED
1.5 m/s to MPC_LAND_ALT1 (10 m) and then at up to 2.9 m/s (MPC_Z_V_AUTO_UP 3). The flights
here are stepped in-process, faster than real time, on the true state. The landing: LAND
from 20 m on the same PX4, 0.7 m/s (MPC_LAND_SPEED) below MPC_LAND_ALT2, then 0.3 m/s
(MPC_LAND_CRWL) from 1 m (MPC_LAND_ALT3, by SIH's range finder) to touchdown.
"""

from __future__ import annotations

import itertools
import math

import pytest

from onboard.constants import GRAVITY
from onboard.sim import SimParams
from onboard.sim.autopilot import _boot_param_values
from onboard.sim.context import SimContext
from onboard.sim.flight import FlightLogic
from onboard.sim.offboard import OffboardInput
from onboard.sim.physics import Multicopter
from onboard.sim.takeoff import TakeoffHandling, TakeoffState

PX4_LIFTOFF_AFTER_ARMING_S = 4.0


def test_takeoff_states_follow_px4s_sequence() -> None:
    tk = TakeoffHandling(spoolup_time_s=1.0, ramp_time_s=3.0, velocity_p_gain=4.0)
    dt = 0.01
    tk.update_state(armed=True, landed=True, want_takeoff=True, dt=dt)
    assert tk.state == TakeoffState.SPOOLUP
    assert tk.update_ramp(dt, 3.0) == pytest.approx(-GRAVITY / 4.0)  # no thrust at rest
    for _ in range(98):
        tk.update_state(True, True, True, dt)
    assert tk.state == TakeoffState.SPOOLUP  # 0.99 s armed
    tk.update_state(True, True, False, dt)
    tk.update_state(True, True, False, dt)
    assert tk.state == TakeoffState.READY_FOR_TAKEOFF  # spooled up, nobody asked to climb
    tk.update_state(True, True, True, dt)
    assert tk.state == TakeoffState.RAMPUP
    limits = []
    while tk.state == TakeoffState.RAMPUP:
        limits.append(tk.update_ramp(dt, 3.0))
        tk.update_state(True, False, True, dt)
    assert len(limits) == pytest.approx(300, abs=2)  # MPC_TKO_RAMP_T
    assert limits[0] == pytest.approx(-GRAVITY / 4.0, abs=0.02)
    assert all(b > a for a, b in itertools.pairwise(limits))
    assert limits[-1] == pytest.approx(3.0, abs=0.02)
    assert tk.state == TakeoffState.FLIGHT
    assert tk.update_ramp(dt, 3.0) == 3.0
    tk.update_state(True, True, False, dt)
    assert tk.state == TakeoffState.READY_FOR_TAKEOFF  # landed again
    tk.update_state(False, True, True, dt)
    assert tk.state == TakeoffState.DISARMED


def _takeoff(
    altitude_m: float, seconds: float, **params: float
) -> list[tuple[float, float, float, float]]:
    """Arm and take off in TAKEOFF mode: (time since arming, true altitude, true climb
    rate, commanded collective thrust) per step."""
    values = _boot_param_values(params)
    ctx = SimContext(SimParams(), values, Multicopter(values), tx=lambda *_: None)
    flight = FlightLogic(ctx, OffboardInput(ctx), send_event=lambda _: None)
    while not ctx.armable():
        flight.step()
    flight.set_armed(True)
    ctx.flight.takeoff_target_z = -altitude_m
    flight.set_mode("TAKEOFF", user=True)
    armed_at = ctx.t
    out = []
    while ctx.t - armed_at < seconds:
        flight.step()
        body = ctx.vehicle.body
        out.append(
            (ctx.t - armed_at, -body.position[2], -body.velocity[2], ctx.vehicle.collective_thrust)
        )
    return out


def _liftoff_s(samples: list[tuple[float, float, float, float]]) -> float:
    return next(t for t, h, _, _ in samples if h > 0.05)


def test_takeoff_leaves_the_ground_when_px4_does() -> None:
    samples = _takeoff(20.0, 8.0)
    # spool-up (COM_SPOOLUP_TIME 1 s): no thrust at all
    assert max(thr for t, _, _, thr in samples if t < 1.0) < 0.01
    # the ramp raises the thrust from nothing; the vehicle stays down until it is past hover
    liftoff = _liftoff_s(samples)
    assert abs(liftoff - PX4_LIFTOFF_AFTER_ARMING_S) < 0.5, liftoff
    ramp = [thr for t, _, _, thr in samples if 1.2 < t < liftoff]
    assert ramp[0] < 0.2 and all(b >= a - 1e-3 for a, b in itertools.pairwise(ramp))


def test_spoolup_time_delays_the_liftoff() -> None:
    default = _liftoff_s(_takeoff(20.0, 8.0))
    later = _liftoff_s(_takeoff(20.0, 9.0, COM_SPOOLUP_TIME=2.0))
    assert later - default == pytest.approx(1.0, abs=0.1)


def test_climbs_at_takeoff_speed_below_land_alt1_then_at_auto_up() -> None:
    samples = _takeoff(30.0, 25.0)
    low = max(vz for _, h, vz, _ in samples if h < 9.0)
    high = max(vz for _, h, vz, _ in samples if h > 11.0)
    assert low < 1.5 + 0.1, low  # MPC_TKO_SPEED
    assert 2.5 < high < 3.0 + 0.1, high  # MPC_Z_V_AUTO_UP, PX4 measured 2.9
    assert max(h for _, h, _, _ in samples) < 30.0 + 0.3
    slower = _takeoff(30.0, 25.0, MPC_Z_V_AUTO_UP=2.0)
    assert max(vz for _, h, vz, _ in slower if h > 11.0) < 2.0 + 0.1
    assert math.isclose(_liftoff_s(slower), _liftoff_s(samples), abs_tol=0.02)


def test_landing_crawls_the_last_metre_by_the_range_finder() -> None:
    values = _boot_param_values({})
    ctx = SimContext(SimParams(), values, Multicopter(values), tx=lambda *_: None)
    flight = FlightLogic(ctx, OffboardInput(ctx), send_event=lambda _: None)
    ctx.vehicle.body.position = (0.0, 0.0, -4.0)
    ctx.vehicle.start_in_air()
    flight.set_armed(True)
    ctx.flight.landed = False
    flight.set_mode("LAND", user=True)
    descent: list[tuple[float, float]] = []
    while ctx.flight.armed and ctx.t < 60.0:
        flight.step()
        body = ctx.vehicle.body
        if not body.on_ground:
            descent.append((-body.position[2], body.velocity[2]))
    assert not ctx.flight.armed  # landed and disarmed
    mid = [vz for h, vz in descent if 2.0 < h < 3.0]
    low = [vz for h, vz in descent if 0.05 < h < 0.3]
    assert max(mid) == pytest.approx(0.7, abs=0.08)  # MPC_LAND_SPEED
    # MPC_LAND_CRWL (PX4 v1.16 SITL's ground truth there: 0.28-0.34 m/s)
    assert min(low) > 0.25 and max(low) < 0.36, (min(low), max(low))
