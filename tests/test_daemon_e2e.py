"""End to end through Zenoh: a ground station asks, the daemon plans, flies and records.

Real simulator (PX4-like, MAVLink over UDP), real MAVSDK, real Zenoh sessions on loopback,
real IPOPT/Clarabel in the planner's worker process, real MCAP files.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from daemon_harness import Flight, make_config, mavlink_port, request_json, running_daemon
from mcap_contract import MCAP_CONTRACT_TOPICS
from mission_fakes import SURVEY_PATH
from waiting import wait_for_sync

from onboard.comms.client import GroundClient
from onboard.comms.messages import PlanRecord, Status, TriggerRecord, ViewpointsRecord
from onboard.record.reader import read_recording, validate_recording
from onboard.sim import SimulatedAutopilot

pytestmark = pytest.mark.slow

# What the daemon records: the contract, plus the status and events it publishes.
CONTRACT_TOPICS = (*MCAP_CONTRACT_TOPICS, "/status", "/events")


async def _client(flight: Flight) -> GroundClient:
    return await asyncio.to_thread(GroundClient, [flight.zenoh_endpoint], vehicle_id="test1")


async def test_survey_flown_end_to_end_through_zenoh(tmp_path: Path) -> None:
    async with running_daemon(tmp_path) as flight:
        client = await _client(flight)
        statuses: list[Status] = []
        client.subscribe_status(statuses.append)
        try:
            reply = await asyncio.to_thread(client.submit, request_json())
            assert reply.accepted, reply
            assert reply.mission_id
            # A second request while the first is active is refused, at once.
            busy = await asyncio.to_thread(client.submit, request_json())
            assert not busy.accepted and busy.error is not None and busy.error.code == "busy"
            await flight.wait_state("SURVEY", timeout_s=60.0)
            plan_reply = await asyncio.to_thread(client.command, "plan")
            assert plan_reply.ok and plan_reply.plan is not None
            assert plan_reply.plan.duration_s > 0
            await flight.wait_mission_done(timeout_s=150.0)
        finally:
            await asyncio.to_thread(client.close)
        daemon = flight.daemon
        assert daemon.state.value == "IDLE"
        assert daemon.last_error is None
        path = [t.to_state for t in daemon.transitions]
        assert path == SURVEY_PATH
        snap = flight.sim.snapshot()
        assert snap.landed and not snap.armed  # the end action (land) was flown to the end
        seen = {s.state for s in statuses if s.mission_id == reply.mission_id}
        assert {"PLANNING", "SURVEY", "FINISHING"} <= seen
        recording_path = Path(daemon.last_recording or "")

    assert recording_path.parent == tmp_path
    assert recording_path.name.endswith(f"_{reply.mission_id}.mcap")
    recording = read_recording(recording_path)
    assert recording.complete, recording.error
    counts = recording.topics()
    for topic in CONTRACT_TOPICS:
        assert counts.get(topic, 0) > 0, f"{topic} missing from the recording: {counts}"
    assert validate_recording(recording) == []
    assert {"request", "config", "versions"} <= set(recording.metadata)

    viewpoints = recording.topic("/survey/viewpoints")[0].decode_as(ViewpointsRecord)
    n = len(viewpoints.viewpoints)
    assert n >= 4
    triggers = [m.decode_as(TriggerRecord) for m in recording.topic("/camera/trigger")]
    assert sorted(t.viewpoint for t in triggers) == list(range(n))  # one trigger per viewpoint
    assert all(t.ok for t in triggers)
    assert counts["/camera/feedback"] == n  # CAMERA_TRIGGER from the autopilot for each
    plan = recording.topic("/survey/plan")[0].decode_as(PlanRecord)
    # Every setpoint sent is recorded: 50 Hz over the pre-roll plus the trajectory.
    expected = 50.0 * (plan.duration_s + 1.2)
    assert 0.9 * expected <= counts["/setpoint"] <= 1.1 * expected + 5
    for trigger in triggers:
        assert trigger.position_ned is not None and all(map(math.isfinite, trigger.position_ned))
        assert trigger.speed is not None and math.isfinite(trigger.speed)


async def test_bad_request_is_refused_and_daemon_keeps_serving(tmp_path: Path) -> None:
    async with running_daemon(tmp_path) as flight:
        client = await _client(flight)
        try:
            bad = await asyncio.to_thread(client.submit, request_json(overlap_side=1.2))
            assert not bad.accepted and bad.error is not None
            assert bad.error.field == "overlap_side"
            assert flight.daemon.state.value == "IDLE" and flight.daemon.mission is None
            unknown = await asyncio.to_thread(client.submit, b'{"area_ned": 5}')
            assert not unknown.accepted and unknown.error is not None
            status = await asyncio.to_thread(client.status)
            assert status is not None and status.state == "IDLE"
            # Accepted without start: waits in READY; abort returns it to IDLE, nothing flew.
            ok = await asyncio.to_thread(client.submit, request_json(start=False))
            assert ok.accepted
            await flight.wait_state("READY", timeout_s=60.0)
            aborted = await asyncio.to_thread(client.command, "abort")
            assert aborted.ok
            await flight.wait_mission_done(timeout_s=10.0)
        finally:
            await asyncio.to_thread(client.close)
        assert flight.daemon.state.value == "IDLE"
        assert not flight.sim.snapshot().armed
        assert flight.sim.snapshot().setpoints_received == 0


def test_sigterm_mid_survey_holds_closes_the_recording_and_exits_0(tmp_path: Path) -> None:
    config, zenoh_port = make_config(tmp_path)
    port = mavlink_port(config)
    config_file = tmp_path / "onboard.toml"
    config_file.write_text(
        f'vehicle_id = "test1"\n[vehicle]\nconnection_url = "udpin://127.0.0.1:{port}"\n'
        f"takeoff_altitude_m = 5.0\n[record]\ndirectory = {json.dumps(str(tmp_path))}\n"
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{zenoh_port}"]\n'
    )
    sim = SimulatedAutopilot(local_port=0, target=("127.0.0.1", port), boot_params={"TRIG_MODE": 1})
    sim.start()
    daemon = subprocess.Popen(
        [sys.executable, "-m", "onboard.cli", "daemon", "--config", str(config_file)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        client = None
        deadline = time.monotonic() + 30.0
        while client is None:
            try:
                candidate = GroundClient([f"tcp/127.0.0.1:{zenoh_port}"], vehicle_id="test1")
                if candidate.status(timeout_s=1.0) is not None:
                    client = candidate
                else:
                    candidate.close()
            except Exception:
                assert time.monotonic() < deadline, "daemon did not come up"
                time.sleep(0.5)
        # A long survey so it is surely mid-flight when the signal comes.
        reply = client.submit(request_json(area_ned=[[8, -10], [80, -10], [80, 10], [8, 10]]))
        assert reply.accepted, reply
        deadline = time.monotonic() + 90.0
        while sim.snapshot().mode != "OFFBOARD":
            assert time.monotonic() < deadline, "never reached OFFBOARD"
            time.sleep(0.1)
        received = sim.snapshot().setpoints_received  # 2 s of the survey: 100 setpoints
        wait_for_sync(
            lambda: sim.snapshot().setpoints_received >= received + 100, 15.0, "2 s of the survey"
        )
        client.close()
        signalled_sim_s = sim.snapshot().time_s
        daemon.send_signal(signal.SIGTERM)
        assert daemon.wait(timeout=60.0) == 0
        output = daemon.stdout.read().decode() if daemon.stdout else ""
        # The vehicle was put in HOLD (shutdown_action) soon after the signal, not left to
        # PX4's offboard-loss failsafe.
        after = [(t, mode) for t, mode in sim.mode_log if t >= signalled_sim_s]
        assert after and after[0][1] == "HOLD", (after, output[-3000:])
        assert after[0][0] - signalled_sim_s < 1.0  # commanded, not PX4's 1 s failsafe
        assert sim.snapshot().mode == "HOLD" and sim.snapshot().armed
    finally:
        if daemon.poll() is None:
            os.kill(daemon.pid, signal.SIGKILL)
        sim.stop()
    recordings = sorted(tmp_path.glob("*.mcap"))
    assert len(recordings) == 1
    recording = read_recording(recordings[0])
    assert recording.complete, recording.error
    states = [m.decode()["to_state"] for m in recording.topic("/state")]
    assert "ABORTING" in states and states[-1] == "IDLE"
    assert recording.topic("/setpoint")
