"""The vehicle room against the simulated PX4, through the real MAVSDK library.

Each scenario boots its own simulator sending to a fresh loopback port where MAVSDK
listens (``udpin://``), so these tests run beside everyone else's.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass

import numpy as np
import pytest
from waiting import wait_for

from onboard.planning.problem import make_problem
from onboard.prediction import plan_flyable
from onboard.sim import SimParams, SimulatedAutopilot
from onboard.testing.ports import free_port as free_udp_port
from onboard.vehicle.camera import (
    CameraPreflightError,
    CameraTrigger,
    MavlinkAutopilotBackend,
    TriggerRules,
    planned_viewpoints,
)
from onboard.vehicle.link import MavsdkVehicle
from onboard.vehicle.protocol import (
    ArmRefused,
    ConnectTimeout,
    FlightMode,
    TelemetrySnapshot,
)
from onboard.vehicle.streamer import SetpointStreamer, StopReason, StreamedSetpoint

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]

V_BLUR = 3.0
#: PX4 SIH's airframe in PX4's names (onboard/resources/vehicles.toml px4-sih-quadx)
SIH_PARAMS = {"SIH_MASS": 1.0, "SIH_T_MAX": 5.0, "SIH_KDV": 1.0, "MPC_TILTMAX_AIR": 45.0}
TRACKING_LAG_S = 0.25
#: A quicker boot for the fault scenarios (position estimates after 1 s instead of PX4's 4 s).
QUICK_BOOT = SimParams(local_position_after_s=0.5, global_position_after_s=1.0)


@contextlib.asynccontextmanager
async def linked_sim(
    params: SimParams | None = None, boot_params: dict[str, float] | None = None
) -> AsyncIterator[tuple[SimulatedAutopilot, MavsdkVehicle]]:
    sim = SimulatedAutopilot(
        params or SimParams(),
        local_port=0,
        target=("127.0.0.1", free_udp_port()),
        boot_params=boot_params if boot_params is not None else {"TRIG_MODE": 1},
    )
    vehicle = MavsdkVehicle(
        sim.mavsdk_url, connect_timeout_s=10.0, health_timeout_s=20.0, command_timeout_s=5.0
    )
    sim.start()
    try:
        await vehicle.connect()
        yield sim, vehicle
    finally:
        await vehicle.close()
        sim.stop()


async def airborne(vehicle: MavsdkVehicle, altitude_m: float) -> TelemetrySnapshot:
    await vehicle.wait_healthy()
    home = vehicle.home_lla
    assert home is not None and home[0] == pytest.approx(SimParams().home_lat_deg, abs=1e-6)
    await vehicle.arm()
    await vehicle.takeoff(altitude_m)
    snap = vehicle.telemetry
    assert snap.in_air and snap.armed and snap.flight_mode is FlightMode.HOLD
    assert snap.relative_altitude_m == pytest.approx(altitude_m, abs=0.6)
    return snap


@dataclass(frozen=True)
class _Sample:
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    acceleration: tuple[float, float, float]


@dataclass(frozen=True)
class Line:
    """North at ``speed`` from the hover point after 1 s of gentle acceleration (faults)."""

    start: tuple[float, float, float]
    speed: float = 2.0
    duration: float = 30.0

    def sample(self, t: float) -> _Sample:
        t = min(max(t, 0.0), self.duration)
        if t < 1.0:
            along, vel, acc = 0.5 * self.speed * t * t, self.speed * t, self.speed
        else:
            along, vel, acc = self.speed * (t - 0.5), self.speed, 0.0
        n, e, d = self.start
        return _Sample((n + along, e, d), (vel, 0.0, 0.0), (acc, 0.0, 0.0))  # u + g


# -- the survey ---------------------------------------------------------------------------


async def test_flies_a_planned_lawnmower_with_one_trigger_per_viewpoint() -> None:
    async with linked_sim() as (sim, vehicle):
        hover = await airborne(vehicle, 10.0)
        h = np.array(hover.position_ned)
        lanes = [(10.0, 0.0), (20.0, 0.0), (30.0, 0.0), (30.0, 12.0), (20.0, 12.0), (10.0, 12.0)]
        waypoints = [h + np.array([n, e, 0.0]) for n, e in lanes]
        # The SIH airframe as the daemon plans it (px4-sih-quadx: drag 1/s, 16 N/kg, tilt
        # 10 deg under PX4's 45), through the same prediction: lanes capped under v_blur.
        problem = make_problem(
            waypoints,
            u_max=16.0,
            v_max=4.0,
            v_blur=V_BLUR,
            switching_points=3,
            start_position=h,
            start_velocity=np.zeros(3),
            drag_per_s=1.0,
            tilt_max_deg=35.0,
            v_max_horizontal=12.0,
            v_max_up=3.0,
            v_max_down=1.5,
        )
        survey = plan_flyable(problem, params=SIH_PARAMS, time_limit_s=30.0).plan
        trajectory = survey.trajectory
        viewpoint_times = [float(t) for t in trajectory.waypoint_times]
        assert len(viewpoint_times) == 6

        # The simulated camera exposes when the command arrives: no latency after it.
        camera = CameraTrigger(
            vehicle,
            MavlinkAutopilotBackend(vehicle),
            rules=TriggerRules(latency_s=0.0, tracking_lag_s=TRACKING_LAG_S),
        )
        await camera.preflight()  # TRIG_MODE = 1 read through MAVSDK's param plugin
        records: list[StreamedSetpoint] = []
        streamer = SetpointStreamer(vehicle, on_setpoint=records.append)
        errors: list[float] = []

        async def measure_tracking() -> None:
            async for snap in vehicle.positions():
                t = streamer.trajectory_time(snap.position_time_s)
                if t is None or t < 0.0:
                    continue
                if t > trajectory.duration:
                    return
                planned = trajectory.sample(t).position
                errors.append(math.dist(snap.position_ned, (float(x) for x in planned)))

        tracker = asyncio.create_task(measure_tracking())
        result, events = await asyncio.gather(
            streamer.run(trajectory),
            camera.run(
                streamer,
                planned_viewpoints(trajectory, viewpoint_times, [tuple(w) for w in waypoints]),
            ),
        )
        tracker.cancel()

        assert result.reason is StopReason.COMPLETED, result.detail
        assert result.hold.acked
        assert [e.index for e in events] == list(range(6))
        assert all(e.accepted for e in events)
        assert {e.fired_by for e in events} <= {"crossing", "closest_approach"}
        speeds = [e.speed for e in events]
        assert max(speeds) <= V_BLUR + 0.5, speeds
        assert len(sim.trigger_log) == 6  # one picture per viewpoint, taken by the autopilot
        assert max(math.hypot(*r.velocity_ned) for r in sim.trigger_log) <= V_BLUR + 0.5
        assert [f.index for f in camera.feedback] == list(range(6))  # CAMERA_TRIGGER, matched
        # Where the pictures were taken: near each viewpoint despite PX4's lag. The
        # simulator has SIH's drag (SIH_KDV) that the planner does not model yet, as PX4
        # SITL does; there the 3 m/s twin line trails by 0.9-1.6 m, so 1.5 m here.
        for event, wp in zip(events, waypoints, strict=True):
            assert math.dist(event.position_ned, wp) < 1.5
            if event.fired_by == "crossing":  # on its plane (a stop: the closest approach)
                assert abs(event.along_m) < 0.15, (event.index, event.along_m)
        # And by the simulator's own account of where each picture was taken.
        for event, taken in zip(events, sim.trigger_log, strict=True):
            if event.fired_by == "crossing":
                v = np.asarray(event.planned_velocity_ned)
                along = float(np.dot(np.asarray(taken.position_ned) - event.viewpoint_ned, v))
                assert abs(along / np.linalg.norm(v)) < 0.15, (event.index, along)
        assert len(errors) > 50 and float(np.mean(errors)) < 1.5, np.mean(errors)
        # Every setpoint the sim received came from us (or MAVSDK re-sending ours).
        assert len(sim.setpoint_log) >= streamer.sent
        assert all(r.phase == "track" for r in records[-10:])

        await vehicle.land(wait=True)
        assert not vehicle.telemetry.armed and not vehicle.telemetry.in_air


# -- faults -------------------------------------------------------------------------------


async def test_link_drop_stops_for_good_and_holds_when_the_link_is_back() -> None:
    async with linked_sim(QUICK_BOOT) as (sim, vehicle):
        hover = await airborne(vehicle, 5.0)
        streamer = SetpointStreamer(vehicle, hold_retry_s=0.2)
        run = asyncio.create_task(streamer.run(Line(hover.position_ned)))
        await asyncio.wait_for(streamer.tracking_started.wait(), timeout=10.0)
        sent = streamer.sent  # two seconds of tracking: 100 setpoints at 50 Hz
        await wait_for(lambda: streamer.sent - sent >= 100, 10.0, "2 s of tracking")
        dropped_at = time.monotonic()
        sent_at_drop = streamer.sent
        sim.drop_link(2.0)
        result = await asyncio.wait_for(run, timeout=20.0)
        relinked_at = dropped_at + 2.0

        assert result.reason is StopReason.TELEMETRY_SILENT
        # the last telemetry arrived up to one 30 Hz period before the drop
        assert 0.45 <= result.stopped_at_s - dropped_at <= 0.7
        assert streamer.sent - sent_at_drop <= 40  # ~0.5 s of setpoints into the void, no more
        # PX4 failed safe to POSCTL on the offboard loss, then took our HOLD once relinked.
        modes = [name for _t, name in sim.mode_log]
        assert "POSCTL" in modes
        assert result.hold.acked
        assert result.hold.acked_at_s is not None and result.hold.acked_at_s >= relinked_at - 0.05
        received = len(sim.setpoint_log)
        await asyncio.sleep(1.5)  # a quiet period: nothing may arrive in it
        assert len(sim.setpoint_log) == received, "stale setpoints reached PX4 after the drop"
        assert sim.snapshot().mode == "HOLD"
        assert modes.index("POSCTL") > len(modes) - 3  # no OFFBOARD re-entry after the loss
        assert "OFFBOARD" not in [name for _t, name in sim.mode_log][modes.index("POSCTL") :]


async def test_hold_never_acknowledged_over_a_dead_link_is_reported_not_hidden() -> None:
    """The link dies for good while tracking: MAVSDK's HOLD commands time out, the streamer
    retries them until ``hold_timeout_s`` and its result says HOLD was commanded but never
    acknowledged (the mission's failure path then knows), while PX4's own offboard failsafe
    has the vehicle."""
    async with linked_sim(QUICK_BOOT) as (sim, vehicle):
        hover = await airborne(vehicle, 5.0)
        streamer = SetpointStreamer(vehicle, hold_timeout_s=3.0, hold_retry_s=0.5)
        run = asyncio.create_task(streamer.run(Line(hover.position_ned)))
        await wait_for(streamer.tracking_started.is_set, 10.0, "tracking")
        sim.drop_link(120.0)
        result = await asyncio.wait_for(run, timeout=30.0)
        sim_mode = sim.snapshot().mode
        sim.drop_link(0.0)  # back, so the link can close cleanly

        assert result.reason is StopReason.TELEMETRY_SILENT
        hold = result.hold
        assert hold.commanded and not hold.acked and hold.acked_at_s is None
        assert hold.attempts >= 1 and hold.last_error is not None
        assert "hold" in hold.last_error
        # PX4's failsafe (COM_OBL_RC_ACT) took over from OFFBOARD; no HOLD of ours got through.
        assert sim_mode == "POSCTL"
        assert [name for _t, name in sim.mode_log][-2:] == ["OFFBOARD", "POSCTL"]


async def test_pilot_mode_switch_stops_the_stream_and_leaves_the_pilot_alone() -> None:
    async with linked_sim(QUICK_BOOT) as (sim, vehicle):
        hover = await airborne(vehicle, 5.0)
        streamer = SetpointStreamer(vehicle)
        run = asyncio.create_task(streamer.run(Line(hover.position_ned)))
        await asyncio.wait_for(streamer.tracking_started.wait(), timeout=10.0)
        sent = streamer.sent  # two seconds of tracking: 100 setpoints at 50 Hz
        await wait_for(lambda: streamer.sent - sent >= 100, 10.0, "2 s of tracking")
        assert vehicle.telemetry.flight_mode is FlightMode.OFFBOARD
        commands_before = len(sim.command_log)
        switched_at = time.monotonic()
        sim.pilot_switch_mode("POSCTL")
        result = await asyncio.wait_for(run, timeout=10.0)

        assert result.reason is StopReason.MODE_LEFT_OFFBOARD
        seen_at = vehicle.telemetry.flight_mode_time_s
        assert result.stopped_at_s - seen_at <= 0.1  # stop within 100 ms of PX4 reporting it
        assert result.stopped_at_s - switched_at <= 0.25  # CURRENT_MODE, asked for at 20 Hz
        assert not result.hold.commanded
        received = len(sim.setpoint_log)
        await asyncio.sleep(1.0)  # a quiet period: nothing may arrive in it
        assert len(sim.setpoint_log) == received  # MAVSDK stopped re-sending, too
        assert sim.snapshot().mode == "POSCTL"
        assert len(sim.command_log) == commands_before  # no mode command fought the pilot


async def test_arming_refused_is_a_clear_error_and_nothing_is_streamed() -> None:
    async with linked_sim(QUICK_BOOT, boot_params={"TRIG_MODE": 0}) as (sim, vehicle):
        await vehicle.wait_healthy()
        with pytest.raises(CameraPreflightError, match="TRIG_MODE is 0"):
            await MavlinkAutopilotBackend(vehicle).preflight()
        sim.set_battery_percent(3.0)  # below BAT_CRIT_THR: PX4's arming check refuses
        with pytest.raises(ArmRefused) as refused:
            await vehicle.arm()
        assert "arm refused" in str(refused.value) and refused.value.result
        assert not vehicle.telemetry.armed
        assert sim.setpoint_log == []


async def test_no_autopilot_is_a_connect_timeout() -> None:
    vehicle = MavsdkVehicle(f"udpin://127.0.0.1:{free_udp_port()}", connect_timeout_s=1.0)
    with pytest.raises(ConnectTimeout, match="no autopilot heartbeat"):
        await vehicle.connect()
