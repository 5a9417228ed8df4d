"""Fault and flood scenarios against the real daemon: one line each.

    .venv/bin/python bench/faults.py                 # every scenario
    .venv/bin/python bench/faults.py link_loss_0.5s --telemetry-timeout-s 0.4
    ONBOARD_PX4_BUILD=.../build/px4_sitl_default \
      unshare -n sh -c 'ip link set lo up && .venv/bin/python bench/faults.py freeze_2s'

The flight faults (link loss 0.5/2/10 s, pilot take-over, a frozen companion computer) are
flown twice, on the simulator and on PX4 SITL, the same way (onboard/testing/fault_flight.py):
the demo survey, the daemon as its own process behind a UDP relay (which drops the link and
sees what reached the autopilot), the fault ``--fault-at-s`` into OFFBOARD. Both rows print
the same columns: the stream's stop reason, the first HOLD the daemon commanded after the
fault ended, the autopilot's modes from the fault on, the setpoints that reached the
autopilot after the fault ended (and how many were not a repeat of the last one before
it), the time from the fault's start to the stream's stop (the daemon's recording). The PX4
row says "skipped: ..." unless ONBOARD_PX4_BUILD is set and this runs in a private network
namespace.

The other scenarios fly the simulator only (they need its hooks: refusals, a stalled
take-off) and print: scenario, outcome, time to detect (fault injected -> the daemon acted),
and data lost (setpoints the streamer sent but the recording lacks; telemetry samples the
link delivered during the mission but the recording lacks; for SIGKILL, the recording's tail
after its last complete chunk). Figures only, never a verdict: the tests assert.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from daemon_harness import Flight, make_config, mavlink_port, request_json, running_daemon  # noqa: E402
from test_faults import (  # noqa: E402
    FillingDisk,
    _client_when_up,
    _crashing_planner,
    _daemon_config,
    _hanging_planner,
    _spawn_daemon,
    _wait_for,
    fault_request,
    flood,
    start_survey,
    use_disk,
)

from onboard.comms.client import ClientError, GroundClient  # noqa: E402
from onboard.record.reader import read_recording  # noqa: E402
from onboard.sim import SimulatedAutopilot  # noqa: E402
from onboard.testing.fault_flight import Fault, fly_fault  # noqa: E402
from onboard.testing.px4_sitl import (  # noqa: E402
    ENV_BUILD,
    Px4SitlError,
    private_netns_problem,
    px4_build_from_env,
)
from onboard.vehicle.link import route_mavsdk_logs  # noqa: E402
from onboard.vehicle.streamer import SetpointStreamer, period_stats  # noqa: E402


@dataclass(frozen=True)
class Line:
    scenario: str
    outcome: str
    detect_s: float | None
    lost: str

    def __str__(self) -> str:
        detect = "-" if self.detect_s is None else f"{self.detect_s * 1e3:.0f} ms"
        return f"{self.scenario:<19}| {self.outcome:<70}| detect {detect:>8} | lost {self.lost}"


class TelemetryCounter:
    """Wall-clock times of every position sample the link delivers (a second subscriber)."""

    def __init__(self, flight: Flight) -> None:
        self.times: list[float] = []
        self._task = asyncio.ensure_future(self._count(flight))

    async def _count(self, flight: Flight) -> None:
        async for _snap in flight.vehicle.positions():
            self.times.append(time.time())

    async def stop(self) -> None:
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._task


def recording_loss(
    flight: Flight, counter: TelemetryCounter, streamer: SetpointStreamer | None
) -> str:
    path = flight.daemon.last_recording
    if not path:
        return "no recording"
    recording = read_recording(Path(path))
    setpoints = len(recording.topic("/setpoint"))
    telemetry = [m.decode()["time"] for m in recording.topic("/telemetry/position_velocity_ned")]
    parts = []
    if streamer is not None:
        parts.append(f"setpoints {streamer.sent - setpoints}/{streamer.sent}")
    if telemetry:
        delivered = [t for t in counter.times if telemetry[0] <= t <= telemetry[-1]]
        parts.append(f"telemetry {max(0, len(delivered) - len(telemetry))}/{len(delivered)}")
    parts.append("file complete" if recording.complete else f"file truncated ({recording.error})")
    return ", ".join(parts)


def _first_transition_after(flight: Flight, states: set[str], since_unix: float) -> float | None:
    for transition in flight.daemon.transitions:
        if transition.to_state in states and transition.time >= since_unix:
            return transition.time
    return None


FLIGHT_FAULTS: dict[str, Fault] = {
    "link_loss_0.5s": Fault("link_loss", 0.5),
    "link_loss_2s": Fault("link_loss", 2.0),
    "link_loss_10s": Fault("link_loss", 10.0),
    "pilot_takeover": Fault("pilot_takeover"),
    "freeze_2s": Fault("freeze", 2.0),
}


def px4_skip_reason() -> str | None:
    """Why the PX4 rows cannot be flown here, or None."""
    try:
        build = px4_build_from_env()
    except Px4SitlError as error:
        return str(error)
    if build is None:
        return f"{ENV_BUILD} is not set (a PX4 SITL build, see the README)"
    return private_netns_problem()


def flight_fault_rows(name: str, fault_at_s: float, vehicle: dict[str, float]) -> list[str]:
    """The same fault on the simulator and on PX4 SITL: one row each."""
    rows = []
    for backend in ("sim", "px4"):
        skip = px4_skip_reason() if backend == "px4" else None
        if skip is not None:
            rows.append(f"{backend:<4}| {name:<16}| skipped: {skip}")
            continue
        try:
            outcome = fly_fault(
                backend,
                FLIGHT_FAULTS[name],
                px4_build=px4_build_from_env(),
                fault_at_s=fault_at_s,
                vehicle_settings=vehicle,
            )
        except Exception as error:  # a bench reports, it does not stop at the first failure
            rows.append(
                f"{backend:<4}| {name:<16}| BENCH FAILED: {type(error).__name__}: {error}"[:160]
            )
            continue
        rows.append(outcome.row())
    return rows


async def refusal(record_dir: Path, scenario: str) -> Line:
    """Offboard refused (in the air), arming refused, take-off stalled (on the ground)."""
    setups: dict[str, Callable[[SimulatedAutopilot], None]] = {
        "offboard_refused": lambda sim: sim.refuse_offboard(),
        "arming_refused": lambda sim: sim.refuse_arming(
            "Arming denied: Preflight Fail: Accel uncalibrated"
        ),
        "takeoff_timeout": lambda sim: sim.stall_takeoff(),
    }
    sections = {"vehicle": {"takeoff_timeout_s": 3.0}} if scenario == "takeoff_timeout" else {}
    async with running_daemon(record_dir, sim_setup=setups[scenario], **sections) as flight:
        started = time.time()
        reply = await flight.daemon.on_survey(fault_request())
        assert reply.accepted, reply
        await flight.wait_mission_done(timeout_s=120.0)
        daemon = flight.daemon
        # The fault "happens" when the daemon asks: offboard start, arm, or take-off.
        asked_state = {
            "offboard_refused": "SURVEY",
            "arming_refused": "ARMING",
            "takeoff_timeout": "TAKEOFF",
        }[scenario]
        asked = _first_transition_after(flight, {asked_state}, started)
        if scenario == "offboard_refused" and asked is not None:  # asked after the pre-roll
            asked += flight.config.vehicle.offboard_preroll_s
        acted = _first_transition_after(flight, {"ABORTING"}, started)
        snap = flight.sim.snapshot()
        outcome = (
            f"{(daemon.last_error or '')[:52]}; PX4 {snap.mode} "
            f"{'armed' if snap.armed else 'disarmed'}"
        )
        detect = None if asked is None or acted is None else acted - asked
        return Line(scenario, outcome, detect, f"setpoints sent {len(flight.sim.setpoint_log)}")


async def planner_fault(record_dir: Path, scenario: str) -> Line:
    planner = {"planner_crash": _crashing_planner, "planner_timeout": _hanging_planner}[scenario]
    async with running_daemon(record_dir, planner={"time_limit_s": 2.0}) as flight:
        flight.daemon.planner = planner
        started = time.time()
        reply = await flight.daemon.on_survey(fault_request())
        assert reply.accepted, reply
        await flight.wait_mission_done(timeout_s=30.0)
        rejected = _first_transition_after(flight, {"REJECTED"}, started)
        status = await flight.daemon.on_command(_status_command())
        outcome = f"{(flight.daemon.last_error or '')[:46]}; daemon {status.status.state}"  # type: ignore[union-attr]
        return Line(scenario, outcome, None if rejected is None else rejected - started, "-")


def _status_command() -> Any:
    return _command("status")


def _command(name: str) -> Any:
    from onboard.comms.messages import Command

    return Command(command=name)  # type: ignore[arg-type]


async def disk_full(record_dir: Path, on_error: str) -> Line:
    disk = FillingDisk()
    async with running_daemon(record_dir, record={"on_error": on_error}) as flight:
        use_disk(flight, disk)
        streamer = await start_survey(flight)
        filled = time.monotonic()
        disk.full.set()
        noticed: float | None = None
        while not (task := flight.daemon._mission_task) or not task.done():
            if noticed is None and "recording failed" in (flight.daemon.last_error or ""):
                noticed = time.monotonic() - filled
            await asyncio.sleep(0.005)
        aborted = any(t.to_state == "ABORTING" for t in flight.daemon.transitions)
        recording = read_recording(sorted(record_dir.glob("*.mcap"))[-1])
        kept = len(recording.topic("/setpoint"))
        outcome = (
            f"stream {streamer.stop_reason.value if streamer.stop_reason else '?'}; "
            f"{'aborted' if aborted else 'flew on'}; daemon {flight.daemon.state.value}; "
            f"PX4 {flight.sim.snapshot().mode}"
        )
        return Line(
            f"disk_full_{on_error}",
            outcome,
            noticed,
            f"setpoints {streamer.sent - kept}/{streamer.sent} (after the disk filled); "
            f"the partial file reads back ({len(recording.messages)} messages)",
        )


async def ground_vanish_and_flood(record_dir: Path, flood_s: float) -> list[Line]:
    watcher_code = (
        "import sys, time\nfrom onboard.comms.client import GroundClient\n"
        "c = GroundClient([sys.argv[1]], vehicle_id='test1')\n"
        "c.subscribe_status(lambda s: print(s.state, flush=True))\ntime.sleep(3600)\n"
    )
    async with running_daemon(record_dir) as flight:
        counter = TelemetryCounter(flight)
        watcher = subprocess.Popen(
            [sys.executable, "-c", watcher_code, flight.zenoh_endpoint], stdout=subprocess.DEVNULL
        )
        try:
            streamer = await start_survey(flight, into_survey_s=0.5)
            await asyncio.sleep(1.0)
            watcher.kill()
            await asyncio.to_thread(watcher.wait, 5.0)
            vanished = time.monotonic()
            client = await asyncio.to_thread(
                GroundClient, [flight.zenoh_endpoint], vehicle_id="test1"
            )
            statuses: list[Any] = []
            client.subscribe_status(statuses.append)
            while not statuses and time.monotonic() - vanished < 5.0:
                await asyncio.sleep(0.01)
            resumed = time.monotonic() - vanished if statuses else None
            await asyncio.to_thread(client.close)
            state_after = flight.daemon.state.value
            flood_started = time.time()
            outcomes = await asyncio.to_thread(
                flood, flight.zenoh_endpoint, fault_request(), 100.0, flood_s
            )
            flood_ended = time.time()
            await flight.wait_mission_done(timeout_s=120.0)
        finally:
            if watcher.poll() is None:
                watcher.kill()
        await counter.stop()
        recording = read_recording(Path(flight.daemon.last_recording or ""))
        sends = [m.decode()["send_time"] for m in recording.topic("/setpoint")]
        window = period_stats([t for t in sends if flood_started <= t <= flood_ended], 0.02)
        counts = {o: outcomes.count(o) for o in sorted(set(outcomes))}
        lost = recording_loss(flight, counter, streamer)
        return [
            Line(
                "ground_vanish",
                f"mission went on ({state_after}), ended "
                f"{streamer.stop_reason.value if streamer.stop_reason else '?'}; status back "
                f"{'-' if resumed is None else f'{resumed:.2f} s'} after reconnect",
                None,
                lost,
            ),
            Line(
                f"flood_{flood_s:g}s",
                f"{len(outcomes)} queries in {flood_ended - flood_started:.1f} s: "
                f"{counts}; setpoint p99 {window.p99_s * 1e3:.2f} ms max {window.max_s * 1e3:.1f} ms",
                None,
                lost,
            ),
        ]


def signal_scenario(record_dir: Path, signum: int) -> Line:
    """The daemon as a process; SIGTERM or SIGKILL two seconds into OFFBOARD."""
    name = "sigterm" if signum == signal.SIGTERM else "sigkill"
    config, zenoh_port = make_config(record_dir)
    port = mavlink_port(config)
    log_file = record_dir / "daemon.log"
    sim = SimulatedAutopilot(local_port=0, target=("127.0.0.1", port), boot_params={"TRIG_MODE": 1})
    sim.start()
    process = _spawn_daemon(
        _daemon_config(record_dir / "d.toml", port, zenoh_port, record_dir), log_file
    )
    try:
        client = _client_when_up(zenoh_port)
        reply = client.submit(
            request_json(end_action="hold", area_ned=[[8, -10], [60, -10], [60, 10], [8, 10]])
        )
        assert reply.accepted, reply
        _wait_for("OFFBOARD", lambda: sim.snapshot().mode == "OFFBOARD", 90.0)
        time.sleep(2.0)
        client.close()
        sent_at, sim_at = time.time(), sim.snapshot().time_s
        process.send_signal(signum)
        code = process.wait(timeout=60.0)
        time.sleep(2.0)  # PX4's offboard-loss failsafe (COM_OF_LOSS_T = 1 s) after a SIGKILL
        after = [(t, mode) for t, mode in sim.mode_log if t >= sim_at]
        detect = after[0][0] - sim_at if after else None
        received = sim.setpoint_log
    finally:
        if process.poll() is None:
            process.kill()
        sim.stop()
    path = next(record_dir.glob(f"*_{reply.mission_id}.mcap"))
    recording = read_recording(path)
    telemetry = [m.decode()["time"] for m in recording.topic("/telemetry/position_velocity_ned")]
    recorded = len(recording.topic("/setpoint"))
    distinct = sum(
        1
        for a, b in zip([None, *received], received, strict=False)
        if a is None or a.position != b.position
    )
    modes = "->".join(mode for _t, mode in after[:3]) or "none"
    outcome = f"exit {code}; PX4 {modes}; file {'complete' if recording.complete else 'truncated'}"
    lost = (
        f"last {max(0.0, sent_at - telemetry[-1]):.2f} s of telemetry before the signal, setpoints "
        f"{max(0, distinct - recorded)}/{distinct} (received by PX4, not recorded)"
    )
    return Line(name, outcome, detect, lost)


def _status_flood(
    client: GroundClient, stop: threading.Event, rate_hz: float, outcomes: list[str]
) -> None:
    """``command status`` at ``rate_hz`` on absolute deadlines until ``stop``; each outcome."""
    start, k = time.monotonic(), 0
    while not stop.is_set() and k < rate_hz * 60:
        try:
            reply = client.command("status", timeout_s=2.0)
            outcomes.append(reply.error.code if reply.error else "ok")
        except ClientError:
            outcomes.append("no reply")
        k += 1
        time.sleep(max(0.0, start + k / rate_hz - time.monotonic()))


async def abort_during_flood(record_dir: Path, rate_hz: float = 2000.0) -> Line:
    """A second station floods ``command status`` from two threads while the operator
    aborts through Zenoh: time from the abort sent to ABORTING and to the stream's stop,
    and how late the setpoints were while the flood ran."""
    async with running_daemon(record_dir) as flight:
        counter = TelemetryCounter(flight)
        streamer = await start_survey(flight)
        mission_id = flight.daemon.mission.mission_id if flight.daemon.mission else None
        flooder, operator = await asyncio.gather(
            *(
                asyncio.to_thread(GroundClient, [flight.zenoh_endpoint], vehicle_id="test1")
                for _ in range(2)
            )
        )
        stop, outcomes = threading.Event(), []
        threads = [
            threading.Thread(target=_status_flood, args=(flooder, stop, rate_hz / 2, outcomes))
            for _ in range(2)
        ]
        flood_started = time.time()
        for thread in threads:
            thread.start()
        try:
            await asyncio.sleep(1.5)
            in_flood = len(outcomes)
            sent, sim_sent = time.time(), flight.sim.snapshot().time_s
            reply = await operator.acommand("abort", mission_id, timeout_s=2.0)
            answered = time.time()
            await asyncio.wait_for(streamer.stopped.wait(), timeout=5.0)
            stream_stopped = time.time()
            await asyncio.sleep(0.5)
        finally:
            stop.set()
            for thread in threads:
                await asyncio.to_thread(thread.join)
            flood_ended = time.time()
            await asyncio.to_thread(flooder.close)
            await asyncio.to_thread(operator.close)
        await flight.wait_mission_done(timeout_s=120.0)
        await counter.stop()
        aborting = _first_transition_after(flight, {"ABORTING"}, sent)
        modes = [(t, mode) for t, mode in flight.sim.mode_log if t >= sim_sent]
        recording = read_recording(Path(flight.daemon.last_recording or ""))
        setpoints = [m.decode() for m in recording.topic("/setpoint")]

        def late_ms(since: float, until: float) -> str:
            late = sorted(s["late_s"] for s in setpoints if since <= s["send_time"] <= until)
            if not late:
                return "no setpoints"
            p99 = late[min(len(late) - 1, int(0.99 * len(late)))]
            return f"{len(late)} late p99 {p99 * 1e3:.2f} max {late[-1] * 1e3:.2f} ms"

        counts = {o: outcomes.count(o) for o in sorted(set(outcomes))}
        rate = in_flood / max(1e-9, sent - flood_started)
        answer = "ok" if reply.ok else f"refused {reply.error.code if reply.error else '?'}"
        outcome = (
            f"abort {answer} in {(answered - sent) * 1e3:.0f} ms; setpoints stopped "
            f"{(stream_stopped - sent) * 1e3:.0f} ms, PX4 "
            f"{modes[0][1] if modes else 'no mode change'} "
            f"{(modes[0][0] - sim_sent) * 1e3 if modes else float('nan'):.0f} ms, ABORTING "
            f"{(aborting - sent) * 1e3 if aborting else float('nan'):.0f} ms after it was sent; "
            f"flood {rate:.0f}/s {counts} for {flood_ended - flood_started:.1f} s; setpoints "
            f"before the flood {late_ms(flood_started - 1.0, flood_started)}, during it "
            f"{late_ms(flood_started, stream_stopped)}"
        )
        detect = (modes[0][0] - sim_sent) if modes else None
        return Line(
            "abort_during_flood", outcome, detect, recording_loss(flight, counter, streamer)
        )


SCENARIOS = (
    "link_loss_0.5s",
    "link_loss_2s",
    "link_loss_10s",
    "pilot_takeover",
    "freeze_2s",
    "offboard_refused",
    "arming_refused",
    "takeoff_timeout",
    "planner_crash",
    "planner_timeout",
    "ground_vanish+flood",
    "sigterm",
    "sigkill",
    "disk_full_continue",
    "disk_full_abort",
)
SCENARIOS = (*SCENARIOS, "abort_during_flood")


async def run(name: str, directory: Path, flood_s: float) -> list[Line]:
    if name in ("offboard_refused", "arming_refused", "takeoff_timeout"):
        return [await refusal(directory, name)]
    if name.startswith("planner_"):
        return [await planner_fault(directory, name)]
    if name.startswith("disk_full_"):
        return [await disk_full(directory, name.removeprefix("disk_full_"))]
    if name == "ground_vanish+flood":
        return await ground_vanish_and_flood(directory, flood_s)
    if name == "abort_during_flood":
        return [await abort_during_flood(directory)]
    if name in ("sigterm", "sigkill"):
        signum = signal.SIGTERM if name == "sigterm" else signal.SIGKILL
        return [await asyncio.to_thread(signal_scenario, directory, signum)]
    raise SystemExit(f"unknown scenario {name!r}; choose from {', '.join(SCENARIOS)}")


async def main(
    names: list[str], flood_s: float, telemetry_timeout_s: float | None, fault_at_s: float
) -> None:
    vehicle = {} if telemetry_timeout_s is None else {"telemetry_timeout_s": telemetry_timeout_s}
    for name in names:
        if name in FLIGHT_FAULTS:
            for row in await asyncio.to_thread(flight_fault_rows, name, fault_at_s, vehicle):
                print(row, flush=True)
            continue
        with tempfile.TemporaryDirectory(prefix=f"faults-{name}-") as directory:
            try:
                lines = await run(name, Path(directory), flood_s)
            except Exception as error:  # a bench reports, it does not stop at the first failure
                lines = [
                    Line(name, f"BENCH FAILED: {type(error).__name__}: {error}"[:90], None, "-")
                ]
            for line in lines:
                print(line, flush=True)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("scenarios", nargs="*", default=list(SCENARIOS))
    parser.add_argument("--flood-s", type=float, default=10.0, help="flood duration (issue: 10 s)")
    parser.add_argument(
        "--telemetry-timeout-s",
        type=float,
        default=None,
        help="vehicle.telemetry_timeout_s for the flight faults (default: config's)",
    )
    parser.add_argument(
        "--fault-at-s",
        type=float,
        default=15.0,
        help="flight faults: seconds into OFFBOARD (issue: 15 s into the demo survey)",
    )
    args = parser.parse_args()
    logging.basicConfig(level=logging.CRITICAL)
    route_mavsdk_logs(logging.CRITICAL)
    asyncio.run(main(args.scenarios, args.flood_s, args.telemetry_timeout_s, args.fault_at_s))
