"""The flight mode as PX4 v1.16 reports it: HEARTBEAT at a fixed 1 Hz (its rate cannot be
raised), CURRENT_MODE as the mode changes once the link asks for it; the simulator does the
same, through the real MAVSDK library."""

from __future__ import annotations

import asyncio
import time

import pytest
from mavsdk.asyncio.plugins.telemetry import FlightMode as MavsdkFlightMode
from waiting import wait_for

from onboard.sim import SimParams, SimulatedAutopilot
from onboard.testing.ports import free_port
from onboard.vehicle.clock import ManualClock
from onboard.vehicle.custom_mode import flight_mode_of
from onboard.vehicle.link import MavsdkVehicle
from onboard.vehicle.protocol import FlightMode, MavlinkMessage
from onboard.vehicle.telemetry_pumps import MODE_REPORT_FRESH_S, TelemetryPumps

MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_RESULT_FAILED = 4
QUICK_BOOT = SimParams(local_position_after_s=0.5, global_position_after_s=1.0)


def _custom(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def test_custom_mode_words_are_px4s_modes_in_mavsdks_names() -> None:
    assert flight_mode_of(_custom(6)) is FlightMode.OFFBOARD
    assert flight_mode_of(_custom(3)) is FlightMode.POSCTL
    assert flight_mode_of(_custom(4, 3)) is FlightMode.HOLD  # AUTO_LOITER
    assert flight_mode_of(_custom(4, 5)) is FlightMode.RETURN_TO_LAUNCH
    assert flight_mode_of(_custom(4, 6)) is FlightMode.LAND
    assert flight_mode_of(_custom(4, 2)) is FlightMode.TAKEOFF
    assert flight_mode_of(_custom(4, 0)) is FlightMode.UNKNOWN  # a bare AUTO names no mode
    assert flight_mode_of(_custom(9)) is FlightMode.UNKNOWN


def _report(custom_mode: int) -> MavlinkMessage:
    return MavlinkMessage("CURRENT_MODE", 1, 1, {"custom_mode": custom_mode}, 0.0)


def test_a_heartbeat_behind_a_mode_report_does_not_bring_the_old_mode_back() -> None:
    clock = ManualClock()
    pumps = TelemetryPumps(clock)
    pumps._on_flight_mode(MavsdkFlightMode.HOLD)
    assert pumps.snapshot.flight_mode is FlightMode.HOLD
    pumps._on_current_mode(_report(_custom(6)))
    assert pumps.snapshot.flight_mode is FlightMode.OFFBOARD
    seen_at = pumps.snapshot.flight_mode_time_s
    clock.advance(0.1)
    pumps._on_flight_mode(MavsdkFlightMode.HOLD)  # sent just before the switch
    assert pumps.snapshot.flight_mode is FlightMode.OFFBOARD
    assert pumps.snapshot.flight_mode_time_s == seen_at
    # a link whose mode reports stopped: HEARTBEAT's mode is taken again
    clock.advance(MODE_REPORT_FRESH_S)
    pumps._on_flight_mode(MavsdkFlightMode.POSCTL)
    assert pumps.snapshot.flight_mode is FlightMode.POSCTL


@pytest.mark.slow
@pytest.mark.timeout(60)
async def test_the_simulator_reports_modes_as_px4_does() -> None:
    sim = SimulatedAutopilot(QUICK_BOOT, local_port=0, target=("127.0.0.1", free_port()))
    vehicle = MavsdkVehicle(sim.mavsdk_url, connect_timeout_s=10.0, command_timeout_s=5.0)
    sim.start()
    try:
        await vehicle.connect()
        await vehicle.wait_healthy()
        # PX4's mavlink_receiver.cpp refuses a HEARTBEAT rate: MAV_RESULT_FAILED
        ack = await vehicle.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, (0.0, 50_000.0))
        assert ack.result == MAV_RESULT_FAILED
        reports = vehicle.mavlink_messages("CURRENT_MODE")
        first = await asyncio.wait_for(anext(reports), timeout=2.0)
        assert flight_mode_of(int(first.fields["custom_mode"])) is vehicle.telemetry.flight_mode
        # disarmed, PX4 takes any mode; each change reaches the link within a few ticks of
        # the 20 Hz CURRENT_MODE the link asked for, not at HEARTBEAT's next second
        latencies = []
        for mode, ours in [("POSCTL", FlightMode.POSCTL), ("HOLD", FlightMode.HOLD)] * 2:
            switched = time.monotonic()
            sim.pilot_switch_mode(mode)
            await wait_for(lambda ours=ours: vehicle.telemetry.flight_mode is ours, 3.0, mode)
            latencies.append(time.monotonic() - switched)
        assert max(latencies) < 0.5, latencies
        await reports.aclose()
    finally:
        await vehicle.close()
        sim.stop()
