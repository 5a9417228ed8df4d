"""The simulator's mode selection and arming on the ground, as PX4 v1.16's Commander does it
(UserModeIntention, ModeChecks), measured on PX4 SITL through MAVSDK:

- disarmed, every mode is accepted (ack 0), OFFBOARD without a setpoint stream and
  position mode without RC included; arming is then refused (TEMPORARILY_REJECTED) in a
  mode that cannot run or that prevents arming (LAND, RTL), and accepted in HOLD;
- after disarming, PX4 takes the user's last mode that does not prevent arming: after a
  LAND from OFFBOARD it is OFFBOARD again, and refuses to arm until HOLD;
- HOLD at speed stops where navigator's stop point is.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator

import pytest
from waiting import wait_for

from onboard.sim import SimParams, SimulatedAutopilot
from onboard.testing.ports import free_port
from onboard.vehicle.link import MavsdkVehicle
from onboard.vehicle.protocol import ArmRefused, FlightMode

QUICK_BOOT = SimParams(local_position_after_s=0.5, global_position_after_s=1.0)
DO_SET_MODE = 176
ARM_DISARM = 400
ACCEPTED, TEMPORARILY_REJECTED = 0, 1
#: (main, sub) custom modes of PX4
MODES = {"OFFBOARD": (6, 0), "POSCTL": (3, 0), "LAND": (4, 6), "RTL": (4, 5), "HOLD": (4, 3)}


@contextlib.asynccontextmanager
async def linked() -> AsyncIterator[tuple[SimulatedAutopilot, MavsdkVehicle]]:
    sim = SimulatedAutopilot(QUICK_BOOT, local_port=0, target=("127.0.0.1", free_port()))
    vehicle = MavsdkVehicle(
        sim.mavsdk_url, connect_timeout_s=10.0, health_timeout_s=20.0, command_timeout_s=5.0
    )
    sim.start()
    try:
        await vehicle.connect()
        await vehicle.wait_healthy()
        await wait_for(lambda: sim.snapshot().armable, 10.0, "armable")
        yield sim, vehicle
    finally:
        await vehicle.close()
        sim.stop()


async def _set_mode(vehicle: MavsdkVehicle, name: str) -> int:
    main, sub = MODES[name]
    return (await vehicle.command_long(DO_SET_MODE, (1.0, float(main), float(sub)))).result


async def _arm(vehicle: MavsdkVehicle) -> int:
    return (await vehicle.command_long(ARM_DISARM, (1.0,))).result


async def test_disarmed_every_mode_is_taken_but_arming_only_where_it_can_run() -> None:
    async with linked() as (sim, vehicle):
        for name in ("OFFBOARD", "POSCTL", "LAND", "RTL"):
            assert await _set_mode(vehicle, name) == ACCEPTED, name
            assert sim.snapshot().mode == name
            assert await _arm(vehicle) == TEMPORARILY_REJECTED, name
            assert not sim.snapshot().armed, name
        # disarmed, the OFFBOARD without setpoints is no offboard loss: no failsafe
        assert not sim.snapshot().offboard_failsafe
        assert await _set_mode(vehicle, "HOLD") == ACCEPTED
        assert await _arm(vehicle) == ACCEPTED
        assert sim.snapshot().armed
        # armed, a mode that cannot run is refused: OFFBOARD with no setpoint stream
        assert await _set_mode(vehicle, "OFFBOARD") == TEMPORARILY_REJECTED
        assert sim.snapshot().mode == "HOLD"


@pytest.mark.slow
async def test_after_landing_from_offboard_it_is_offboard_again_and_arms_after_hold() -> None:
    async with linked() as (sim, vehicle):
        await vehicle.arm()
        await vehicle.takeoff(2.0)
        position = vehicle.telemetry.position_ned
        await vehicle.send_setpoint(position, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
        await vehicle.start_offboard()
        assert sim.snapshot().mode == "OFFBOARD"
        await vehicle.release_offboard()
        await vehicle.land(wait=True)  # LAND, touchdown, auto-disarm (COM_DISARM_LAND)
        await wait_for(lambda: not sim.snapshot().armed, 10.0, "disarmed")
        assert sim.snapshot().mode == "OFFBOARD"
        assert [name for _t, name in sim.mode_log][-3:] == ["OFFBOARD", "LAND", "OFFBOARD"]
        await wait_for(
            lambda: vehicle.telemetry.flight_mode is FlightMode.OFFBOARD, 3.0, "OFFBOARD seen"
        )
        with pytest.raises(ArmRefused):
            await vehicle.arm()
        await vehicle.hold()
        await vehicle.arm()
        assert sim.snapshot().armed and sim.snapshot().mode == "HOLD"


@pytest.mark.slow
async def test_hold_at_speed_stops_at_navigators_stop_point() -> None:
    """HOLD from 6 m/s (the daemon's abort): 12 s on, PX4 v1.16 SITL was 19.0 m on from 8.8 m/s
    and 6.2 m from 4.3 m/s, at Navigator::preproject_stop_point's v (v / 2a + 0.6 s), at
    the altitude it was commanded at, where v^2 / 2a had the simulator stop at 13.8 m and
    3.7 m."""
    async with linked() as (sim, vehicle):
        await vehicle.arm()
        await vehicle.takeoff(3.0)
        here = vehicle.telemetry.position_ned
        nan = float("nan")
        await vehicle.send_setpoint(here, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
        await vehicle.start_offboard()
        steady_since: float | None = None
        for _ in range(600):  # at most 12 s of 50 Hz setpoints
            await vehicle.send_setpoint((nan, nan, here[2]), (6.0, 0.0, 0.0), (nan,) * 3, 0.0)
            snap = sim.snapshot()
            if snap.velocity_ned[0] > 5.5 and steady_since is None:
                steady_since = snap.time_s
            if steady_since is not None and snap.time_s - steady_since > 1.5:
                break
            await asyncio.sleep(0.02)
        await vehicle.release_offboard()
        start = sim.snapshot()
        await vehicle.hold()
        v = start.velocity_ned[0]
        assert v > 5.5, start
        expected = v * (v / (2 * 3.0) + 0.6)  # MPC_ACC_HOR 3 m/s^2
        north: list[float] = []

        def twelve_seconds_on() -> bool:  # the probe's window on PX4, on the sim's clock
            snap = sim.snapshot()
            north.append(snap.position_ned[0] - start.position_ned[0])
            return snap.time_s - start.time_s >= 12.0

        await wait_for(twelve_seconds_on, 30.0, "12 s of HOLD", poll_s=0.05)
        end = sim.snapshot()
        assert end.mode == "HOLD"
        # PX4: past the stop point by 0.5 / 0.8 m after 12 s, by 1.6 / 2.3 m at most
        assert abs(north[-1] - expected) < 1.0, (north[-1], expected, v)
        assert expected < max(north) < expected + 2.5, (max(north), expected, v)
        assert abs(end.position_ned[2] - start.position_ned[2]) < 0.3


@pytest.mark.parametrize(
    ("north_m", "altitude_m", "cone_deg", "return_m"),
    [
        (6.0, 5.0, 45, 6.0),  # PX4 SITL: 6.3 m (estimate) from 6 m north at 5 m
        (3.0, 8.0, 45, 8.0),  # PX4 SITL: 8.1 m: no climb within the cone
        (1.5, 1.0, 45, 3.0),  # inside NAV_ACC_RAD (2 m): twice the distance
        (20.0, 10.0, 45, 30.0),  # beyond RTL_MIN_DIST: RTL_RETURN_ALT (PX4 SITL: 30.0 m)
        (3.0, 8.0, 0, 30.0),  # no cone: always RTL_RETURN_ALT
        (20.0, 40.0, 45, 40.0),  # above RTL_RETURN_ALT already: returns where it is
    ],
)
def test_rtl_return_altitude_is_px4s_cone(
    north_m: float, altitude_m: float, cone_deg: int, return_m: float
) -> None:
    """RTL's climb (RTL::calculate_return_alt_from_cone_half_angle): the simulator climbed
    to RTL_RETURN_ALT from anywhere, 30 m from 6 m north of home where PX4 v1.16 SITL
    stayed at 6 m, and took 47.7 s to disarm against PX4's 25.1 s."""
    sim = SimulatedAutopilot(
        QUICK_BOOT,
        local_port=0,
        target=("127.0.0.1", free_port()),
        boot_params={"RTL_CONE_ANG": cone_deg},
    )
    try:
        sim._state.body.position = (north_m, 0.0, -altitude_m)
        sim._flight.set_mode("RTL", user=True)
        assert sim._ctx.flight.rtl_alt_z == pytest.approx(-return_m)
    finally:
        sim.stop()
