"""Faults cannot make the daemon lose control or data (issue 7, faults part).

Every test flies the real daemon against the simulated PX4 (MAVLink over UDP, real MAVSDK,
real Zenoh on loopback, real MCAP files, the planner in its worker process) and injects one
fault through the simulator's hooks, the ground link, the recorder's opener or a signal.
Each asserts what the vehicle saw (the simulator's setpoint, mode and command logs) as well
as what the daemon said (state, last error, status, events, recording).
"""

from __future__ import annotations

import asyncio
import errno
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import pytest
from daemon_harness import Flight, make_config, mavlink_port, request_json, running_daemon
from waiting import wait_for

from onboard.analysis import analyze_recording
from onboard.comms.client import GroundClient, NoReply
from onboard.comms.messages import Event, Status
from onboard.mission.planner import PlanningJob, run_in_worker
from onboard.mission.planner import plan_in_worker as _plan_in_worker
from onboard.record.reader import read_recording
from onboard.record.writer import McapRecorder, mission_metadata
from onboard.sim import SimulatedAutopilot
from onboard.vehicle.streamer import SetpointStreamer, StopReason, period_stats

pytestmark = pytest.mark.slow

#: Small and low: take-off to 5 m, survey at 8 m (the harness's), ends in HOLD (no landing
#: to wait for): the faults come a second into the survey.
FAULT_SURVEY: dict[str, Any] = {"end_action": "hold"}


def fault_request(**changes: Any) -> bytes:
    return request_json(**{**FAULT_SURVEY, **changes}).encode()


async def start_survey(
    flight: Flight, into_survey_s: float = 1.0, **changes: Any
) -> SetpointStreamer:
    """Submit, wait until the trajectory is being tracked for ``into_survey_s``."""
    reply = await flight.daemon.on_survey(fault_request(**changes))
    assert reply.accepted, reply
    deadline = time.monotonic() + 90.0
    while True:
        streamer = flight.daemon._streamer
        if streamer is not None and streamer.tracking_started.is_set():
            break
        task = flight.daemon._mission_task
        assert task is not None and not task.done() and time.monotonic() < deadline, (
            f"never tracking: {flight.daemon.state.value} {flight.daemon.last_error}"
        )
        await asyncio.sleep(0.01)
    # Into the survey by that many setpoints (seconds of the stream's beat), not wall time.
    sent = streamer.sent
    await wait_for(
        lambda: (
            streamer.sent - sent >= into_survey_s / streamer.period or streamer.stopped.is_set()
        ),
        into_survey_s + 10.0,
        f"{into_survey_s:g} s of the survey streamed",
    )
    assert not streamer.stopped.is_set(), streamer.stop_detail
    return streamer


async def wait_stopped(streamer: SetpointStreamer, timeout_s: float) -> float:
    """Monotonic time this task saw the stop latch (one loop turn after it, at most)."""
    await asyncio.wait_for(streamer.stopped.wait(), timeout=timeout_s)
    return time.monotonic()


async def ground_client(flight: Flight) -> GroundClient:
    return await asyncio.to_thread(GroundClient, [flight.zenoh_endpoint], vehicle_id="test1")


def modes_after(sim: SimulatedAutopilot, t_sim: float) -> list[str]:
    return [mode for t, mode in sim.mode_log if t >= t_sim]


def setpoints_after(sim: SimulatedAutopilot, t_sim: float) -> int:
    return sum(1 for record in sim.setpoint_log if record.time_s >= t_sim)


# --------------------------------------------------------------------------------------
# MAVLink link lost mid-survey
# --------------------------------------------------------------------------------------


#: "Notices within 0.5 s": the silence rule is checked on the 20 ms setpoint ticks, and the
#: last message before a drop is up to a period old, so a 0.5 s rule notices after 0.50-0.55 s
#: and misses most 0.5 s drops outright (the link is back before a tick sees 0.5 s of
#: silence). 0.4 s notices every drop of 0.5 s or more within 0.5 s.
TELEMETRY_TIMEOUT_S = 0.4


@pytest.mark.parametrize("drop_s", [0.5, 2.0, 10.0])
async def test_link_loss_stops_the_stream_for_good_and_holds_when_the_link_answers(
    tmp_path: Path, drop_s: float
) -> None:
    async with running_daemon(
        tmp_path, vehicle={"telemetry_timeout_s": TELEMETRY_TIMEOUT_S}
    ) as flight:
        sim, daemon = flight.sim, flight.daemon
        streamer = await start_survey(flight)
        dropped_at = time.monotonic()
        sim_dropped_at = sim.snapshot().time_s
        sim.drop_link(drop_s)
        stopped_at = await wait_stopped(streamer, timeout_s=drop_s + 2.0)
        detect_s = stopped_at - dropped_at
        assert streamer.stop_reason == StopReason.TELEMETRY_SILENT, streamer.stop_detail
        # Noticed from the silence itself, within 0.5 s of the drop.
        assert TELEMETRY_TIMEOUT_S - 0.05 <= detect_s <= 0.5, detect_s
        await flight.wait_mission_done(timeout_s=drop_s + 40.0)
        sim_back_at = sim_dropped_at + drop_s
        snap = sim.snapshot()
        after = modes_after(sim, sim_dropped_at)
        # Never a stale setpoint once the link answered, so PX4 never went back to OFFBOARD.
        assert setpoints_after(sim, sim_back_at) == 0, sim.setpoint_log[-3:]
        assert "OFFBOARD" not in after, after
        assert after and after[-1] == "HOLD" and snap.mode == "HOLD", after
        if drop_s > 1.2:  # PX4's own failsafe flew the gap: POSCTL after COM_OF_LOSS_T
            assert after[0] == "POSCTL", after
        hold_at = next(t for t, mode in sim.mode_log if t >= sim_dropped_at and mode == "HOLD")
        assert hold_at - sim_back_at < 1.5, (hold_at, sim_back_at)  # commanded at once
        assert snap.armed and not snap.landed
        assert daemon.state.value == "IDLE"
        assert daemon.last_error is not None and "no telemetry" in daemon.last_error
        states = [t.to_state for t in daemon.transitions]
        assert states[-2:] == ["ABORTING", "IDLE"]
        recording = read_recording(Path(daemon.last_recording or ""))
        assert recording.complete
        logs = [m.decode()["message"] for m in recording.topic("/log")]
        assert any("telemetry_silent" in line for line in logs), logs[-5:]


# --------------------------------------------------------------------------------------
# The pilot takes over
# --------------------------------------------------------------------------------------


async def test_pilot_mode_switch_stops_streaming_at_once_and_leaves_the_vehicle_to_the_pilot(
    tmp_path: Path,
) -> None:
    async with running_daemon(tmp_path) as flight:
        sim, daemon = flight.sim, flight.daemon
        client = await ground_client(flight)
        statuses: list[Status] = []
        events: list[Event] = []
        client.subscribe_status(statuses.append)
        client.subscribe_events(events.append)
        try:
            streamer = await start_survey(flight)
            switched_at = time.monotonic()
            sim_switched_at = sim.snapshot().time_s
            sim.pilot_switch_mode("POSCTL")
            stopped_at = await wait_stopped(streamer, timeout_s=2.0)
            await flight.wait_mission_done(timeout_s=15.0)
            await wait_for(  # the last status and events on their way to the client
                lambda: statuses and statuses[-1].state == "IDLE" and events,
                3.0,
                "the IDLE status at the client",
            )
        finally:
            await asyncio.to_thread(client.close)
        assert streamer.stop_reason == StopReason.MODE_LEFT_OFFBOARD, streamer.stop_detail
        assert stopped_at - switched_at < 0.1, stopped_at - switched_at
        # What the vehicle saw: setpoints end soon after the switch (the stream's last tick
        # plus at most one of MAVSDK's 20 Hz re-sends before its plugin is released), and
        # nothing is commanded after it.
        last = sim.setpoint_log[-1].time_s
        assert last - sim_switched_at < 0.1 + 0.05, last - sim_switched_at
        assert modes_after(sim, sim_switched_at) == ["POSCTL"]
        mav_cmd_do_set_mode = 176
        assert not [
            c
            for c in sim.command_log
            if c.time_s >= sim_switched_at and c.command == mav_cmd_do_set_mode
        ]
        assert sim.snapshot().mode == "POSCTL" and sim.snapshot().armed
        # What the daemon said: ABORTING with the reason, then IDLE with last_error.
        assert daemon.state.value == "IDLE"
        assert daemon.last_error is not None and "POSCTL" in daemon.last_error
        aborting = [t for t in daemon.transitions if t.to_state == "ABORTING"]
        assert len(aborting) == 1 and "POSCTL" in aborting[0].reason
        assert "pilot" in aborting[0].reason
        assert [t.to_state for t in daemon.transitions][-2:] == ["ABORTING", "IDLE"]
        assert any(s.state == "ABORTING" and s.message and "POSCTL" in s.message for s in statuses)
        assert statuses[-1].state == "IDLE" and statuses[-1].last_error == daemon.last_error
        assert any(
            e.kind == "transition" and e.data and e.data.get("to_state") == "ABORTING"
            for e in events
        )
        recording = read_recording(Path(daemon.last_recording or ""))
        recorded = [m.decode() for m in recording.topic("/state")]
        assert any(r["to_state"] == "ABORTING" and "POSCTL" in r["reason"] for r in recorded)


# --------------------------------------------------------------------------------------
# Refusals on the way up: offboard, arming, take-off
# --------------------------------------------------------------------------------------


async def test_offboard_refused_aborts_cleanly_with_the_reason(tmp_path: Path) -> None:
    async with running_daemon(tmp_path, sim_setup=lambda sim: sim.refuse_offboard()) as flight:
        sim, daemon = flight.sim, flight.daemon
        reply = await daemon.on_survey(fault_request())
        assert reply.accepted, reply
        await flight.wait_mission_done(timeout_s=90.0)
        assert daemon.state.value == "IDLE"
        assert daemon.last_error is not None
        assert "offboard start failed" in daemon.last_error and "DENIED" in daemon.last_error
        states = [t.to_state for t in daemon.transitions]
        assert "SURVEY" in states and states[-2:] == ["ABORTING", "IDLE"]
        assert "OFFBOARD" not in [mode for _t, mode in sim.mode_log]
        snap = sim.snapshot()
        assert snap.mode == "HOLD" and snap.armed and not snap.landed  # hovering where it was
        recording = read_recording(Path(daemon.last_recording or ""))
        assert recording.complete
        assert any(
            "offboard start failed" in m.decode()["reason"] for m in recording.topic("/state")
        )


async def test_arming_refused_and_takeoff_timeout_abort_cleanly(tmp_path: Path) -> None:
    denial = "Arming denied: Preflight Fail: Accel uncalibrated"
    async with running_daemon(
        tmp_path,
        vehicle={"takeoff_timeout_s": 3.0},
        sim_setup=lambda sim: sim.refuse_arming(denial),
    ) as flight:
        sim, daemon = flight.sim, flight.daemon
        reply = await daemon.on_survey(fault_request())
        assert reply.accepted, reply
        await flight.wait_mission_done(timeout_s=60.0)
        assert daemon.last_error is not None and daemon.last_error.startswith("arming failed")
        assert "DENIED" in daemon.last_error and "Accel uncalibrated" in daemon.last_error
        assert [t.to_state for t in daemon.transitions][-3:] == ["ARMING", "ABORTING", "IDLE"]
        assert not sim.snapshot().armed and sim.setpoint_log == []

        # Same daemon, next mission: arming works, but the motors never lift the vehicle.
        sim.refuse_arming(None)
        sim.stall_takeoff()
        daemon.transitions.clear()
        reply = await daemon.on_survey(fault_request())
        assert reply.accepted, reply
        await flight.wait_mission_done(timeout_s=60.0)
        assert daemon.last_error is not None and daemon.last_error.startswith("takeoff failed")
        assert "not finished within 3 s" in daemon.last_error
        assert [t.to_state for t in daemon.transitions][-3:] == ["TAKEOFF", "ABORTING", "IDLE"]
        await wait_for(lambda: sim.snapshot().landed, 3.0, "landed after the stalled take-off")
        snap = sim.snapshot()
        assert not snap.armed and snap.landed  # disarmed on the ground, never left in TAKEOFF
        assert sim.setpoint_log == []
        assert daemon.state.value == "IDLE"


# --------------------------------------------------------------------------------------
# The planner's worker crashes or overruns
# --------------------------------------------------------------------------------------


async def _crashing_planner(job: PlanningJob, time_limit_s: float) -> Any:
    return await run_in_worker(os._exit, 3, time_limit_s=time_limit_s)


async def _killed_planner(job: PlanningJob, time_limit_s: float) -> Any:
    return await run_in_worker(signal.raise_signal, signal.SIGKILL, time_limit_s=time_limit_s)


async def _hanging_planner(job: PlanningJob, time_limit_s: float) -> Any:
    return await run_in_worker(time.sleep, 3600.0, time_limit_s=time_limit_s)


async def _real_planner(job: PlanningJob, time_limit_s: float) -> Any:
    return await _plan_in_worker(job, 60.0)


async def test_planner_crash_or_overrun_rejects_with_the_reason_and_the_daemon_lives_on(
    tmp_path: Path,
) -> None:
    import multiprocessing

    # The limit counts the worker's start (a spawned interpreter importing the planner):
    # on a loaded machine that alone has taken more than 1 s, and a crash then read as an
    # overrun. 5 s leaves the crash cases their own reasons and still ends the hang.
    async with running_daemon(tmp_path, planner={"time_limit_s": 5.0}) as flight:
        daemon = flight.daemon
        cases: list[tuple[Callable[..., Any], str]] = [
            (_crashing_planner, "planner worker died (exit code 3)"),
            (_killed_planner, f"planner worker died (exit code -{int(signal.SIGKILL)})"),
            (_hanging_planner, "planner exceeded its time limit of 5 s"),
        ]
        for planner, reason in cases:
            daemon.planner = planner
            daemon.transitions.clear()
            started = time.monotonic()
            reply = await daemon.on_survey(fault_request())
            assert reply.accepted, reply
            await flight.wait_mission_done(timeout_s=20.0)
            rejected = [t for t in daemon.transitions if t.to_state == "REJECTED"]
            assert len(rejected) == 1 and reason in rejected[0].reason, daemon.transitions
            assert daemon.state.value == "IDLE" and daemon.last_error is not None
            assert reason in daemon.last_error
            assert time.monotonic() - started < 15.0  # the limit holds, the child is gone
            assert multiprocessing.active_children() == []
        # Alive and well: the next request plans with the real planner.
        daemon.planner = _real_planner
        reply = await daemon.on_survey(fault_request(start=False))
        assert reply.accepted, reply
        await flight.wait_state("READY", timeout_s=60.0)
        await daemon.on_command(_command("abort"))
        await flight.wait_mission_done(timeout_s=10.0)
        assert not flight.sim.snapshot().armed


def _command(name: str) -> Any:
    from onboard.comms.messages import Command

    return Command(command=name)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------
# Recording disk full
# --------------------------------------------------------------------------------------


class FillingDisk:
    """Files whose writes fail with ENOSPC once ``full`` is set, as on a full card."""

    def __init__(self) -> None:
        self.full = threading.Event()
        self.failed_writes = 0

    def open(self, path: Path) -> IO[bytes]:
        return _DiskFile(open(path, "xb", buffering=0), self)  # the recorder closes it


class _DiskFile:
    def __init__(self, raw: Any, disk: FillingDisk) -> None:
        self._raw = raw
        self._disk = disk

    def write(self, data: bytes) -> int:
        if self._disk.full.is_set():
            self._disk.failed_writes += 1
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return int(self._raw.write(data))

    def tell(self) -> int:
        return int(self._raw.tell())

    def flush(self) -> None:
        self._raw.flush()

    def close(self) -> None:
        self._raw.close()


def use_disk(flight: Flight, disk: FillingDisk) -> None:
    """The harness's recorder factory, writing through ``disk``."""
    config, daemon = flight.config, flight.daemon
    loop = asyncio.get_running_loop()

    def recorder(mission_id: str, metadata: Any) -> McapRecorder:
        records = mission_metadata(mission_id=mission_id, vehicle_id=config.vehicle_id)
        records.update(metadata)
        return McapRecorder(
            config.record.directory,
            mission_id,
            records,
            flush_interval_s=config.record.flush_interval_s,
            loop=loop,
            on_error=daemon._recording_failed,
            opener=disk.open,
        )

    daemon.recorder_factory = recorder


@pytest.mark.parametrize("on_error", ["continue", "abort"])
async def test_disk_full_is_published_and_the_flight_continues_or_aborts_as_configured(
    tmp_path: Path, on_error: str
) -> None:
    disk = FillingDisk()
    async with running_daemon(tmp_path, record={"on_error": on_error}) as flight:
        sim, daemon = flight.sim, flight.daemon
        use_disk(flight, disk)
        client = await ground_client(flight)
        events: list[Event] = []
        client.subscribe_events(events.append)
        try:
            streamer = await start_survey(flight)
            disk.full.set()
            deadline = time.monotonic() + 5.0
            while "recording failed" not in (daemon.last_error or ""):
                assert time.monotonic() < deadline, "the full disk went unnoticed"
                await asyncio.sleep(0.01)
            if on_error == "continue":
                # The survey flies on without its recording; the ground ends it here (the
                # test's time budget), which must not touch the recording's error either.
                sent = streamer.sent
                await wait_for(
                    lambda: streamer.sent - sent >= 100 or streamer.stopped.is_set(),
                    10.0,
                    "2 s more of the survey",
                )
                assert daemon.state.value == "SURVEY" and not streamer.stopped.is_set()
                await daemon.on_command(_command("abort"))
            await flight.wait_mission_done(timeout_s=90.0)
            # No crash: the daemon still answers.
            status = await asyncio.to_thread(client.status)
        finally:
            await asyncio.to_thread(client.close)
        assert status is not None and status.state == "IDLE"
        assert disk.failed_writes >= 1
        errors = [e for e in events if e.kind == "error" and "recording" in e.message]
        assert errors and "No space left on device" in errors[0].message, [
            e.message for e in events
        ]
        assert [t.to_state for t in daemon.transitions][-2:] == ["ABORTING", "IDLE"]
        aborting = next(t for t in daemon.transitions if t.to_state == "ABORTING")
        if on_error == "continue":
            assert streamer.stop_reason == StopReason.ABORTED
            assert aborting.reason == "abort commanded by the ground station"
        else:
            assert streamer.stop_reason == StopReason.ABORTED
            assert "recording failed" in aborting.reason and "No space left" in aborting.reason
        assert sim.snapshot().mode == "HOLD"  # the end action (or the abort's hold) held
    # What reached the disk before it filled stays readable.
    files = list(tmp_path.glob("*.mcap"))
    assert len(files) == 1 and Path(daemon.last_recording or "") == files[0]
    partial = read_recording(files[0])
    assert not partial.complete and partial.topic("/setpoint") and partial.topic("/survey/plan")


# --------------------------------------------------------------------------------------
# The ground link: a query flood, a ground station that vanishes
# --------------------------------------------------------------------------------------

#: A ground station in its own process, printing each status it receives.
WATCHER = """
import sys, time
from onboard.analysis import analyze_recording
from onboard.comms.client import GroundClient, NoReply
client = GroundClient([sys.argv[1]], vehicle_id="test1")
client.subscribe_status(lambda status: print(status.state, flush=True))
time.sleep(3600)
"""


def flood(endpoint: str, payload: bytes, rate_hz: float, duration_s: float) -> list[str]:
    """Survey queries at ``rate_hz`` on absolute deadlines from this thread; each outcome."""
    client = GroundClient([endpoint], vehicle_id="test1")
    outcomes: list[str] = []
    try:
        start = time.monotonic()
        k = 0
        while time.monotonic() < start + duration_s:
            try:
                reply = client.submit(payload, timeout_s=2.0)
                outcomes.append(
                    "accepted" if reply.accepted else str(reply.error and reply.error.code)
                )
            except NoReply:
                outcomes.append("no reply")
            k += 1
            time.sleep(max(0.0, start + k / rate_hz - time.monotonic()))
    finally:
        client.close()
    return outcomes


def _read_line(process: subprocess.Popen[bytes], timeout_s: float) -> str:
    """The next stdout line of ``process`` ('' if none comes in time)."""
    lines: list[str] = []
    reader = threading.Thread(
        target=lambda: lines.append(process.stdout.readline().decode() if process.stdout else ""),
        daemon=True,
    )
    reader.start()
    reader.join(timeout_s)
    return lines[0].strip() if lines else ""


FLOOD_S = 3.0  # bench/faults.py floods for the full 10 s


async def test_query_flood_and_a_vanishing_ground_station_leave_the_flight_alone(
    tmp_path: Path,
) -> None:
    async with running_daemon(tmp_path) as flight:
        daemon = flight.daemon
        watcher = subprocess.Popen(
            [sys.executable, "-c", WATCHER, flight.zenoh_endpoint], stdout=subprocess.PIPE
        )
        try:
            streamer = await start_survey(flight, into_survey_s=0.5)
            seen = await asyncio.to_thread(_read_line, watcher, 15.0)
            assert seen in {"PLANNING", "READY", "PREFLIGHT", "ARMING", "TAKEOFF", "SURVEY"}
            flood_started = time.time()
            flooding = asyncio.ensure_future(
                asyncio.to_thread(flood, flight.zenoh_endpoint, fault_request(), 100.0, FLOOD_S)
            )
            await asyncio.sleep(FLOOD_S / 2)
            # Mid-flood, mid-flight: the watching ground station dies without a goodbye.
            watcher.kill()
            await asyncio.to_thread(watcher.wait, 5.0)
            outcomes = await flooding
            flood_ended = time.time()
            assert daemon.state.value == "SURVEY" and not streamer.stopped.is_set()
            # A ground station comes back: status resumes at once.
            client = await ground_client(flight)
            statuses: list[Status] = []
            client.subscribe_status(statuses.append)
            try:
                deadline = time.monotonic() + 3.0
                while not statuses and time.monotonic() < deadline:
                    await asyncio.sleep(0.05)
                assert statuses and statuses[-1].state == "SURVEY", statuses
                assert statuses[-1].mission_id == daemon.mission.mission_id  # type: ignore[union-attr]
            finally:
                await asyncio.to_thread(client.close)
            # Still flying its survey through all of it; the ground ends it (time budget).
            assert not streamer.stopped.is_set() and daemon.last_error is None
            await daemon.on_command(_command("abort"))
            await flight.wait_mission_done(timeout_s=30.0)
        finally:
            if watcher.poll() is None:
                watcher.kill()
                watcher.wait(5.0)
        assert streamer.stop_reason == StopReason.ABORTED, streamer.stop_detail
        assert streamer.stop_detail == "abort commanded by the ground station"
        assert [t.to_state for t in daemon.transitions][-3:] == ["SURVEY", "ABORTING", "IDLE"]
        # Every query was answered (busy: a mission is flying, or the rate limit), none lost.
        assert len(outcomes) >= 0.9 * 100.0 * FLOOD_S, len(outcomes)
        assert set(outcomes) == {"busy"}, {o: outcomes.count(o) for o in set(outcomes)}
        # ... and the setpoint stream kept its beat meanwhile (recorded send times).
        recording = read_recording(Path(daemon.last_recording or ""))
        sends = [m.decode()["send_time"] for m in recording.topic("/setpoint")]
        window = [t for t in sends if flood_started <= t <= flood_ended]
        stats = period_stats(window, 0.02)
        assert stats.sent >= 0.9 * 50.0 * (flood_ended - flood_started)
        # The beat, not the benchmark's figure (bench/streamer.py prints the p99 lateness
        # under load): no interval over 40 ms, and 99 % within 5 ms of the 20 ms period.
        assert stats.gaps == 0, stats
        assert stats.p99_s <= 0.020 + 0.005, stats


# --------------------------------------------------------------------------------------
# SIGKILL mid-survey, then a restart
# --------------------------------------------------------------------------------------


def _daemon_config(path: Path, mavlink: int, zenoh_port: int, record_dir: Path) -> Path:
    path.write_text(
        f'vehicle_id = "test1"\n[vehicle]\nconnection_url = "udpin://127.0.0.1:{mavlink}"\n'
        f"takeoff_altitude_m = 5.0\n[record]\ndirectory = {json.dumps(str(record_dir))}\n"
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{zenoh_port}"]\n'
    )
    return path


def _spawn_daemon(config_file: Path, log_file: Path) -> subprocess.Popen[bytes]:
    with log_file.open("ab") as log:
        return subprocess.Popen(
            [sys.executable, "-m", "onboard.cli", "daemon", "--config", str(config_file)],
            stdout=log,
            stderr=subprocess.STDOUT,
        )


def _client_when_up(zenoh_port: int, timeout_s: float = 30.0) -> GroundClient:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            client = GroundClient([f"tcp/127.0.0.1:{zenoh_port}"], vehicle_id="test1")
            if client.status(timeout_s=1.0) is not None:
                return client
            client.close()
        except Exception:
            pass
        assert time.monotonic() < deadline, "daemon did not come up"
        time.sleep(0.3)


def _wait_for(what: str, check: Callable[[], bool], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def test_sigkill_mid_survey_restart_starts_clean_and_the_killed_run_is_analysable(
    tmp_path: Path,
) -> None:
    config, first_port = make_config(tmp_path)
    port = mavlink_port(config)
    _, second_port = make_config(tmp_path)
    log_file = tmp_path / "daemon.log"
    sim = SimulatedAutopilot(local_port=0, target=("127.0.0.1", port), boot_params={"TRIG_MODE": 1})
    sim.start()
    processes: list[subprocess.Popen[bytes]] = []
    try:
        processes.append(
            _spawn_daemon(
                _daemon_config(tmp_path / "first.toml", port, first_port, tmp_path), log_file
            )
        )
        client = _client_when_up(first_port)
        # High enough that PX4's failsafe descent (0.85 m/s without RC) outlasts the restart.
        reply = client.submit(
            request_json(
                altitude_m=16.0,
                area_ned=[[8, -10], [60, -10], [60, 10], [8, 10]],
                end_action="hold",
            )
        )
        assert reply.accepted, reply
        _wait_for(
            "OFFBOARD above 12 m",
            lambda: sim.snapshot().mode == "OFFBOARD" and -sim.snapshot().position_ned[2] > 12.0,
            90.0,
        )
        received = sim.snapshot().setpoints_received  # a second of the survey: 50 setpoints
        _wait_for(
            "a second of the survey",
            lambda: sim.snapshot().setpoints_received >= received + 50,
            10.0,
        )
        client.close()
        killed_at = time.time()
        sim_killed_at = sim.snapshot().time_s
        processes[0].send_signal(signal.SIGKILL)
        assert processes[0].wait(timeout=10.0) == -signal.SIGKILL

        processes.append(
            _spawn_daemon(
                _daemon_config(tmp_path / "second.toml", port, second_port, tmp_path), log_file
            )
        )
        client = _client_when_up(second_port)
        published: list[Status] = []
        client.subscribe_status(published.append)
        try:
            status = client.status()
            assert status is not None and status.state == "IDLE" and status.mission_id is None
            assert status.last_error is None
            # It says the vehicle is flying (PX4's failsafe has it) and commands nothing.
            _wait_for(
                "the airborne report",
                lambda: any("in the air in POSCTL" in (s.message or "") for s in published),
                10.0,
            )
            assert sim.snapshot().armed and not sim.snapshot().landed
            commands = [c.command for c in sim.command_log if c.time_s > sim_killed_at]
            assert not set(commands) & {176, 21, 20, 400}, commands  # set mode, land, RTL, arm
            # A new survey is accepted, then refused by preflight: the vehicle is in the air.
            second = client.submit(request_json())
            assert second.accepted, second
            _wait_for(
                "the preflight refusal",
                lambda: (
                    (s := client.status()) is not None
                    and s.state == "IDLE"
                    and "already armed or in the air" in (s.last_error or "")
                ),
                60.0,
            )
        finally:
            client.close()
        modes = [mode for t, mode in sim.mode_log if t >= sim_killed_at]
        assert modes[:1] == ["POSCTL"] and "OFFBOARD" not in modes, modes
        assert not [r for r in sim.setpoint_log if r.time_s > sim_killed_at + 0.1]
        processes[1].send_signal(signal.SIGTERM)
        assert processes[1].wait(timeout=30.0) == 0
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()
                process.wait(5.0)
        sim.stop()
    killed = next(tmp_path.glob(f"*_{reply.mission_id}.mcap"))
    recording = read_recording(killed)
    assert not recording.complete  # no footer: the process died mid-chunk
    last_telemetry = max(
        m.decode()["time"] for m in recording.topic("/telemetry/position_velocity_ned")
    )
    assert killed_at - last_telemetry <= 1.0, killed_at - last_telemetry
    analysis, _series, _data = analyze_recording(killed)
    assert analysis.file.truncated and analysis.has_survey
    assert analysis.file.last_unix_s >= killed_at - 1.0
    assert analysis.setpoint_stream is not None and analysis.file.last_state == "SURVEY"
    assert math.isfinite(analysis.file.first_unix_s)


# --------------------------------------------------------------------------------------
# The companion computer freezes (SIGSTOP for 2 s, then SIGCONT) mid-survey
# --------------------------------------------------------------------------------------


def test_a_frozen_daemon_process_stops_for_good_holds_and_names_the_stall(
    tmp_path: Path,
) -> None:
    """The daemon as a process behind the relay (as on PX4, tests/px4/test_px4_faults.py):
    the stall is the reason, HOLD is commanded on the resume, no new setpoint follows."""
    from onboard.testing.fault_flight import Fault, fly_fault

    outcome = fly_fault(
        "sim",
        Fault("freeze", 2.0),
        fault_at_s=3.0,
        workdir=tmp_path,
        request={**json.loads(request_json()), "end_action": "hold"},
    )
    assert outcome.stream_reason == StopReason.LOOP_STALLED.value, outcome
    words = outcome.stream_detail.split()
    assert words[:3] == ["setpoint", "loop", "stalled"] and float(words[3]) >= 2.0, outcome
    assert outcome.daemon_reason == f"survey stopped: {outcome.stream_detail}", outcome
    assert outcome.hold_after_s is not None and outcome.hold_after_s >= 0.0, outcome
    assert outcome.modes[0] == "OFFBOARD" and outcome.modes[-1] == "HOLD", outcome
    assert "OFFBOARD" not in outcome.modes[1:], outcome
    assert outcome.new_setpoints_after == 0, outcome
    assert outcome.final_state == "IDLE"
