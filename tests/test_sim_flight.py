"""One simulated flight, flown with the real MAVSDK 4 client, checked against PX4 v1.16.

The tests after the boot share one simulator and one MAVSDK connection (module scope, one
xdist worker). Each brings the vehicle into the state it needs (on the ground, hovering,
in OFFBOARD) itself, so every test passes alone and in any order; in file order (boot +
health, arming refused, takeoff, offboard + line tracking, offboard loss and re-entry,
pilot switch, camera gating, parameters, land + disarm) no state is set up twice. Figures
are compared with the PX4 SITL measurements within about 30 %.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from collections.abc import AsyncIterator

import pytest
import pytest_asyncio
from mavsdk.asyncio.plugins.action import ActionError
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkMessage
from mavsdk.asyncio.plugins.offboard import (
    AccelerationNed,
    OffboardError,
    PositionNedYaw,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.telemetry import FlightMode
from pymavlink.dialects.v20 import common as mavlink
from sim_fixtures import SimLink, mode_change_time, sim_with_mavsdk, within
from waiting import wait_for

from onboard.sim import SimParams
from onboard.sim.manoeuvres import (
    PX4_V116_MEASURED,
    tracking_figures,
    twin_manoeuvres,
    within_band,
)

pytestmark = [
    pytest.mark.slow,
    pytest.mark.asyncio(loop_scope="module"),
    pytest.mark.xdist_group("sim_flight"),  # one worker holds the shared simulator
]

ALT = 10.0
#: Position estimates after 0.5 s / 1 s instead of PX4's 1 s / 4 s: for a simulator of its own.
QUICK_BOOT = SimParams(local_position_after_s=0.5, global_position_after_s=1.0)


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def link() -> AsyncIterator[SimLink]:
    async with sim_with_mavsdk() as lk:
        await wait_for(lambda: lk.sim.snapshot().armable, 10.0, "the simulator armable")
        yield lk


async def _flight_mode_is(link: SimLink, mode: FlightMode, timeout_s: float = 3.0) -> None:
    """MAVSDK's decoded mode follows the heartbeat, which comes at 1 Hz."""

    async def seen() -> bool:
        return await link.telemetry.flight_mode() == mode

    await wait_for(seen, timeout_s, f"MAVSDK showing {mode.name}", poll_s=0.1)


async def _on_ground(link: SimLink) -> None:
    """Disarmed on the ground and armable (lands first if a test before left it flying)."""
    sim = link.sim
    if sim.snapshot().armed:
        await link.action.land()
        await wait_for(lambda: not sim.snapshot().armed, 40.0, "disarmed after LAND")
    if sim.snapshot().mode != "HOLD":
        # as PX4 does, a landing from OFFBOARD leaves it in OFFBOARD, where it cannot arm
        await link.action.hold()
        await wait_for(lambda: sim.snapshot().mode == "HOLD", 3.0, "HOLD on the ground")
    await wait_for(lambda: sim.snapshot().armable, 10.0, "armable on the ground")


async def _hovering(link: SimLink, alt: float = ALT) -> None:
    """Airborne near ``alt`` in HOLD (takes off first if on the ground)."""
    sim = link.sim
    if not sim.snapshot().armed:
        await _on_ground(link)
        await link.action.set_takeoff_altitude(alt)
        await link.action.arm()
        await link.action.takeoff()
        await wait_for(
            lambda: sim.snapshot().mode == "HOLD" and -sim.snapshot().position_ned[2] > 0.9 * alt,
            30.0,
            "hovering after takeoff",
        )
    elif sim.snapshot().mode != "HOLD":
        await link.action.hold()
        await wait_for(lambda: sim.snapshot().mode == "HOLD", 3.0, "HOLD")


async def _in_offboard(link: SimLink, alt: float = ALT) -> None:
    """Hovering in OFFBOARD on a setpoint at ``alt`` (MAVSDK keeps resending it)."""
    if link.sim.snapshot().mode == "OFFBOARD":
        return
    await _hovering(link, alt)
    n0, e0, _d0 = link.sim.snapshot().position_ned
    await _send_pva(link, n0, e0, -alt, (0, 0, 0), (0, 0, 0))
    await link.offboard.start()
    await wait_for(lambda: link.sim.snapshot().mode == "OFFBOARD", 2.0, "OFFBOARD")


async def test_boot_health_timeline_and_arming_refused() -> None:
    """Local position + home OK ~1 s after boot, global + armable ~4 s; arming refused before."""
    async with sim_with_mavsdk() as link:  # its own simulator: the timeline starts at boot
        await _check_boot_timeline(link)


async def _check_boot_timeline(link: SimLink) -> None:
    first: dict[str, float] = {}
    refused: ActionError | None = None
    while "armable" not in first:
        h = await link.telemetry.health()
        now = link.since_boot()
        for name, ok in (
            ("local", h.is_local_position_ok),
            ("home", h.is_home_position_ok),
            ("global", h.is_global_position_ok),
            ("armable", h.is_armable),
        ):
            if ok and name not in first:
                first[name] = now
        if refused is None and "local" in first and now > 1.5:
            with pytest.raises(ActionError) as info:
                await link.action.arm()
            refused = info.value
        assert now < 8.0, f"health never became OK: {first}"
        await asyncio.sleep(0.05)
    assert 0.7 <= first["local"] <= 1.5, first
    assert 0.7 <= first["home"] <= 1.6, first
    assert within(first["global"], 4.0) and within(first["armable"], 4.0), first
    # The refusal is a clear ack, not a timeout: PX4 answers TEMPORARILY_REJECTED.
    assert refused is not None and refused.result.name == "COMMAND_DENIED", refused
    acks = [c for c in link.sim.command_log if c.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert acks and acks[0].result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert (acks[0].source_system, acks[0].source_component) == (245, 190)  # to the sender
    assert not link.sim.snapshot().armed
    # Heartbeat decoded by MAVSDK: PX4 autopilot, AUTO/LOITER shown as HOLD.
    assert await link.telemetry.flight_mode() == FlightMode.HOLD
    assert not await link.telemetry.armed()


async def test_takeoff_climb_rate_time_and_overshoot(link: SimLink) -> None:
    await _on_ground(link)
    await link.action.set_takeoff_altitude(ALT)
    await link.action.arm()
    t0_sim = link.sim.snapshot().time_s
    await link.action.takeoff()
    samples: list[tuple[float, float]] = []
    modes: set[FlightMode] = set()
    t95: float | None = None
    while True:
        s = link.sim.snapshot()
        samples.append((s.time_s - t0_sim, -s.position_ned[2]))
        modes.add(await link.telemetry.flight_mode())
        if t95 is None and -s.position_ned[2] >= 0.95 * ALT:
            t95 = s.time_s - t0_sim
        if t95 is not None and s.time_s - t0_sim > t95 + 2.5:
            break
        assert s.time_s - t0_sim < 20.0, "takeoff did not reach 9.5 m in 20 s"
        await asyncio.sleep(0.04)
    t2 = next(t for t, h in samples if h >= 2.0)
    t8 = next(t for t, h in samples if h >= 8.0)
    climb = 6.0 / (t8 - t2)
    overshoot = max(h for _, h in samples) - ALT
    assert t95 is not None and within(t95, 11.5), t95
    assert within(climb, 1.37), climb
    assert overshoot < 0.3, overshoot
    # HOLD -> TAKEOFF -> HOLD, seen through MAVSDK's heartbeat decoding.
    assert FlightMode.TAKEOFF in modes
    await wait_for(lambda: link.sim.snapshot().mode == "HOLD", 3.0, "HOLD after takeoff")
    assert await link.telemetry.flight_mode() in (FlightMode.HOLD, FlightMode.TAKEOFF)
    await _flight_mode_is(link, FlightMode.HOLD)  # the next regular heartbeat carries it
    assert await link.telemetry.in_air()


async def _send_pva(link: SimLink, n: float, e: float, d: float, v: tuple, a: tuple) -> None:
    await link.offboard.set_position_velocity_acceleration_ned(
        PositionNedYaw(n, e, d, 0.0),
        VelocityNedYaw(v[0], v[1], v[2], 0.0),
        AccelerationNed(a[0], a[1], a[2]),
    )


async def test_offboard_refused_then_started_after_one_setpoint(link: SimLink) -> None:
    await _hovering(link)
    n0, e0, _d0 = link.sim.snapshot().position_ned
    await _send_pva(link, n0, e0, -ALT, (0, 0, 0), (0, 0, 0))
    link.sim.refuse_offboard(True)
    with pytest.raises(OffboardError):
        await link.offboard.start()
    assert link.sim.snapshot().mode == "HOLD"
    link.sim.refuse_offboard(False)
    count_before = link.sim.snapshot().setpoints_received
    await link.offboard.start()  # a single setpoint was enough: MAVSDK resends it at 20 Hz
    assert link.sim.snapshot().mode == "OFFBOARD"
    assert count_before >= 1
    # MAVSDK keeps the last setpoint alive by itself (at 20 Hz: 7 in about 0.35 s).
    await wait_for(
        lambda: link.sim.snapshot().setpoints_received - count_before >= 7,
        2.0,
        "MAVSDK resending the setpoint",
    )


async def test_line_tracking_figures_match_px4(link: SimLink) -> None:
    """The twin's 3 m/s abrupt-stop line, p + v + a at 50 Hz on absolute deadlines, raw
    MAVSDK: inside issue 10's band of PX4 v1.16 SITL's measured figures (RMS / p95 / max
    0.956 / 1.544 / 1.605 m, flown 21.0 s; tests/test_sim_physics.py)."""
    await _in_offboard(link)
    n0, e0, _d0 = link.sim.snapshot().position_ned
    line = next(m for m in twin_manoeuvres() if m.name == "line_3ms_abrupt")
    line = line.at_origin((n0, e0, -ALT))
    samples: list[tuple[float, tuple[float, float, float]]] = []
    period = 0.02
    t_start = time.monotonic() + period
    k = 0
    while True:
        deadline = t_start + k * period
        await asyncio.sleep(max(0.0, deadline - time.monotonic()))
        t = time.monotonic() - t_start
        sp = line.sample(t)
        await _send_pva(link, *sp.position, sp.velocity, sp.acceleration)
        samples.append((t, link.sim.snapshot().position_ned))
        if t > line.duration:
            break
        k += 1
    fig = tracking_figures(line, samples)
    print("line tracking (live, MAVSDK 50 Hz):", {k: round(v, 3) for k, v in fig.items()})
    for name, reference in PX4_V116_MEASURED[line.name].items():
        assert within_band(fig[name], reference), (name, round(fig[name], 3), reference, fig)
    # Attitude follows the thrust: the last sample hovers level.
    assert abs(link.sim.snapshot().attitude_rpy[1]) < math.radians(3)


async def test_offboard_loss_posctl_descent_and_reentry(link: SimLink) -> None:
    """Setpoints stop reaching PX4: POSCTL ~1.06 s later, descent ~0.85 m/s; back to
    OFFBOARD by itself within 0.2 s when they return (why the daemon must never resume)."""
    sim = link.sim
    assert not sim.snapshot().rc_present  # without RC, PX4's failsafe descends
    await _in_offboard(link)
    n0, e0, _d0 = sim.snapshot().position_ned
    stop = asyncio.Event()
    sent = [0]

    async def stream() -> None:
        while not stop.is_set():
            await _send_pva(link, n0, e0, -ALT, (0, 0, 0), (0, 0, 0))
            sent[0] += 1
            await asyncio.sleep(0.02)

    streamer = asyncio.create_task(stream())
    try:
        await wait_for(lambda: sent[0] >= 10, 2.0, "our 50 Hz stream running")
        sim.drop_link(2.2)
        t_drop = sim.snapshot().time_s
        await wait_for(lambda: sim.snapshot().mode == "POSCTL", 2.0, "POSCTL after the loss")
        last_sp = max(r.time_s for r in sim.setpoint_log if r.time_s <= t_drop + 0.01)
        t_posctl = mode_change_time(sim, "POSCTL", t_drop)
        assert t_posctl is not None
        assert within(t_posctl - last_sp, 1.06, 0.1), t_posctl - last_sp
        assert sim.snapshot().offboard_failsafe
        # Descending (NED z down), no RC: the descent settles while the link is still down.
        await wait_for(
            lambda: within(sim.snapshot().velocity_ned[2], 0.85) or sim.snapshot().link_up,
            2.0,
            "the failsafe descent",
        )
        vz = sim.snapshot().velocity_ned[2]
        assert within(vz, 0.85), vz
        # Link back: MAVSDK and our loop are still sending -> PX4 re-enters OFFBOARD.
        await wait_for(lambda: sim.snapshot().mode == "OFFBOARD", 2.0, "OFFBOARD re-entered")
        t_back = mode_change_time(sim, "OFFBOARD", t_posctl)
        first_new = min(r.time_s for r in sim.setpoint_log if r.time_s > t_posctl)
        assert t_back is not None and 0.0 < t_back - first_new <= 0.2, t_back - first_new
        # PX4 reports the failsafe with EVENT messages, never STATUSTEXT: the one PX4
        # v1.16 SITL sent (commander_failsafe_enter_generic, OFFBOARD -> position mode).
        loss_events = [(te, e) for te, e in sim.event_log if te > t_drop]
        assert [e.id for _, e in loss_events] == [31382480], loss_events
        assert within(loss_events[0][0] - last_sp, 1.06, 0.1)
        await _flight_mode_is(link, FlightMode.OFFBOARD)
    finally:
        stop.set()
        await streamer


async def test_pilot_switch_to_posctl_is_final() -> None:
    """A pilot's mode switch ends OFFBOARD for good even though setpoints keep coming.

    Its own simulator (quick boot, low hover): RC stays present after the switch, which
    would turn the shared vehicle's later offboard-loss failsafe from a descent into a hold.
    """
    async with sim_with_mavsdk(QUICK_BOOT) as link:
        await _in_offboard(link, alt=3.0)
        await _check_pilot_switch(link)


async def _check_pilot_switch(link: SimLink) -> None:
    sim = link.sim
    sim.pilot_switch_mode("POSCTL")
    s = sim.snapshot()
    z0, count = s.position_ned[2], s.setpoints_received
    # MAVSDK keeps resending the setpoint at 20 Hz meanwhile: 15 of them reach PX4.
    await wait_for(
        lambda: sim.snapshot().setpoints_received - count >= 15, 3.0, "setpoints after the switch"
    )
    s = sim.snapshot()
    assert s.mode == "POSCTL" and not s.offboard_failsafe and s.rc_present
    assert abs(s.position_ned[2] - z0) < 0.5  # sticks centred: holds altitude
    await link.action.hold()
    await wait_for(lambda: sim.snapshot().mode == "HOLD", 1.0, "HOLD after the pilot's switch")


async def test_camera_silent_with_trig_mode_0_and_boot_only_param(link: SimLink) -> None:
    sim = link.sim
    seen: list[str] = []

    subscribed: list[str] = []

    async def watch(name: str) -> None:
        subscribed.append(name)  # MAVSDK subscribes in the same step, at the first __anext__
        async for msg in link.direct.subscribe_message(name):
            if name != "COMMAND_ACK" or json.loads(msg.fields_json)["command"] == 203:
                seen.append(name)

    watchers = [asyncio.create_task(watch(n)) for n in ("COMMAND_ACK", "CAMERA_TRIGGER")]
    await wait_for(lambda: len(subscribed) == 2, 1.0, "the MAVLink subscriptions")
    digicams_before = sum(1 for c in sim.command_log if c.command == 203)
    digicam = {
        "target_system": 1,
        "target_component": 1,
        "command": 203,
        "confirmation": 0,
        "param1": 0,
        "param2": 0,
        "param3": 0,
        "param4": 0,
        "param5": 1,
        "param6": 0,
        "param7": 0,
    }
    await link.direct.send_message(
        MavlinkMessage("COMMAND_LONG", 245, 190, 1, 1, json.dumps(digicam))
    )
    await wait_for(
        lambda: sum(1 for c in sim.command_log if c.command == 203) > digicams_before,
        2.0,
        "the digicam command at the autopilot",
    )
    await asyncio.sleep(0.3)  # a quiet period: an answer would be sent on receipt
    assert seen == []  # TRIG_MODE 0: camera_trigger not running, nobody answers
    assert [c.result for c in sim.command_log if c.command == 203][digicams_before:] == [None]
    # PARAM_SET of the INT32 TRIG_MODE (bytewise) is accepted and echoed...
    await link.param.set_param_int("TRIG_MODE", 1)
    assert await link.param.get_param_int("TRIG_MODE") == 1
    assert sim.param("TRIG_MODE") == 1
    # ...but changes nothing until reboot.
    assert sim.effective_param("TRIG_MODE") == 0
    await link.direct.send_message(
        MavlinkMessage("COMMAND_LONG", 245, 190, 1, 1, json.dumps(digicam))
    )
    await wait_for(
        lambda: sum(1 for c in sim.command_log if c.command == 203) > digicams_before + 1,
        2.0,
        "the second digicam command at the autopilot",
    )
    await asyncio.sleep(0.3)  # quiet period, as above
    assert seen == [] and sim.snapshot().triggers == 0
    for w in watchers:
        w.cancel()
    # A float parameter through MAVSDK, changing behaviour live.
    assert await link.param.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)


async def test_land_touchdown_landed_disarm_then_hold(link: SimLink) -> None:
    sim = link.sim
    await _hovering(link)
    start_alt = -sim.snapshot().position_ned[2]
    assert within(start_alt, ALT, 0.1)
    t0 = sim.snapshot().time_s
    await link.action.land()
    touchdown: float | None = None
    landed: float | None = None
    while sim.snapshot().armed:
        s = sim.snapshot()
        if touchdown is None and s.position_ned[2] >= -0.01:
            touchdown = s.time_s - t0
        if landed is None and s.landed:
            landed = s.time_s - t0
        assert s.time_s - t0 < 30.0, "not disarmed 30 s after LAND"
        await asyncio.sleep(0.05)
    disarmed = sim.snapshot().time_s - t0
    assert touchdown is not None and within(touchdown, 13.0), touchdown
    assert landed is not None and landed > touchdown
    assert within(disarmed - landed, 2.0, 0.15), disarmed - landed
    assert within(disarmed, 20.0), disarmed
    assert sim.snapshot().mode == "HOLD"
    await _flight_mode_is(link, FlightMode.HOLD)

    async def disarmed() -> bool:
        return not await link.telemetry.armed()

    await wait_for(disarmed, 3.0, "MAVSDK showing disarmed", poll_s=0.1)
