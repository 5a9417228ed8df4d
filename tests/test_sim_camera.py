"""Camera triggering on a simulator booted with TRIG_MODE = 1, seen through real MAVSDK."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator

import pytest
import pytest_asyncio
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkMessage
from sim_fixtures import SimLink, sim_with_mavsdk

pytestmark = pytest.mark.asyncio(loop_scope="module")

DIGICAM_SHOT = {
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


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def link() -> AsyncIterator[SimLink]:
    async with sim_with_mavsdk(boot_params={"TRIG_MODE": 1}) as lk:
        yield lk


async def _collect(link: SimLink, name: str, into: list[dict]) -> None:
    async for msg in link.direct.subscribe_message(name):
        into.append(json.loads(msg.fields_json))


async def test_one_shot_is_acked_fast_and_answered(link: SimLink) -> None:
    triggers: list[dict] = []
    captured: list[dict] = []
    tasks = [
        asyncio.create_task(_collect(link, "CAMERA_TRIGGER", triggers)),
        asyncio.create_task(_collect(link, "CAMERA_IMAGE_CAPTURED", captured)),
    ]
    await asyncio.sleep(0.1)
    cmd = MavlinkMessage("COMMAND_LONG", 245, 190, 1, 1, json.dumps(DIGICAM_SHOT))
    t0 = time.monotonic()
    ack = await link.direct.send_command(cmd)
    ack_s = time.monotonic() - t0
    assert json.loads(ack.fields_json)["result"] == 0  # MAV_RESULT_ACCEPTED
    assert ack_s < 0.05, ack_s
    await asyncio.sleep(0.3)
    assert [t["seq"] for t in triggers] == [1]
    assert len(captured) == 1 and captured[0]["capture_result"] == 1
    assert abs(captured[0]["lat"] * 1e-7 - link.sim.params.home_lat_deg) < 1e-4
    assert link.sim.snapshot().triggers == 1

    # Camera silent: the command is still acked, the feedback never comes.
    link.sim.camera_silent(True)
    ack = await link.direct.send_command(cmd)
    assert json.loads(ack.fields_json)["result"] == 0
    await asyncio.sleep(0.3)
    assert len(triggers) == 1 and len(captured) == 1
    assert [r.feedback_sent for r in link.sim.trigger_log] == [True, False]
    for t in tasks:
        t.cancel()


async def test_link_drop_silences_both_directions(link: SimLink) -> None:
    """During a drop the autopilot neither hears commands nor sends anything."""
    link.sim.camera_silent(False)
    beats: list[dict] = []
    task = asyncio.create_task(_collect(link, "HEARTBEAT", beats))
    await asyncio.sleep(1.1)
    assert beats, "no heartbeat before the drop"
    link.sim.drop_link(1.5)
    n_before = link.sim.snapshot().triggers
    cmd = MavlinkMessage("COMMAND_LONG", 245, 190, 1, 1, json.dumps(DIGICAM_SHOT))
    await link.direct.send_message(cmd)
    await asyncio.sleep(0.2)
    count = len(beats)
    await asyncio.sleep(1.1)
    assert len(beats) == count  # nothing out
    assert link.sim.snapshot().triggers == n_before  # nothing in
    assert not link.sim.snapshot().link_up
    await asyncio.sleep(1.0)
    assert len(beats) > count and link.sim.snapshot().link_up
    task.cancel()


async def test_param_list_types_and_bytewise_ints(link: SimLink) -> None:
    params = await link.param.get_all_params()
    ints = {p.name: p.value for p in params.int_params}
    floats = {p.name: p.value for p in params.float_params}
    assert ints["TRIG_MODE"] == 1  # boot value, decoded bytewise by MAVSDK
    assert ints["COM_OBL_RC_ACT"] == 0
    assert floats["COM_OF_LOSS_T"] == pytest.approx(1.0)
    assert floats["MPC_XY_VEL_MAX"] == pytest.approx(12.0)


async def test_low_battery_makes_vehicle_unarmable(link: SimLink) -> None:
    sim = link.sim
    deadline = time.monotonic() + 6.0
    while not (await link.telemetry.health()).is_armable:
        assert time.monotonic() < deadline, "never armable"
        await asyncio.sleep(0.1)
    sim.set_battery_percent(5.0)
    await asyncio.sleep(1.3)  # next SYS_STATUS + heartbeat
    assert not (await link.telemetry.health()).is_armable
    deadline = time.monotonic() + 2.5  # BATTERY_STATUS comes at 0.5 Hz, as on PX4
    while (await link.telemetry.battery()).remaining_percent > 6.0:
        assert time.monotonic() < deadline, "BATTERY_STATUS never showed 5 %"
        await asyncio.sleep(0.1)
    sim.set_battery_percent(80.0)
    await asyncio.sleep(1.3)
    assert (await link.telemetry.health()).is_armable
