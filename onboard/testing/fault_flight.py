"""One flight fault, flown the same way against the simulator and against PX4 SITL.

Why it is shaped like this: a fault row means the same thing on both autopilots only if
everything but the autopilot is identical. So the daemon always runs as its own process
(``onboard daemon``, as in the field: it can be frozen with SIGSTOP without freezing the
autopilot or the observer), always talks to the autopilot through :class:`UdpRelay` (the
link-loss fault, and the observer of what really reached the autopilot), and the ground
station is a real Zenoh client. Only the autopilot and the pilot differ:

- the simulator, with its RC mode switch (``pilot_switch_mode``);
- PX4 SITL (a private network namespace is required), with a second MAVLink client on
  PX4's ground-station link (UDP 18570 -> 14550) as the pilot: it streams centred sticks
  (MANUAL_CONTROL, as QGroundControl's virtual joystick does) and commands POSCTL with
  MAV_CMD_DO_SET_MODE.

The outcome is read from outside the daemon: PX4's modes and the setpoints and set-mode
commands that reached it (the relay's tap), and the daemon's own account (its recording).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from onboard.comms.client import GroundClient
from onboard.record.channels import Topic
from onboard.record.reader import read_recording
from onboard.testing.ports import free_port
from onboard.testing.udp_relay import (
    MSG_SET_POSITION_TARGET_LOCAL_NED,
    Address,
    Direction,
    UdpRelay,
)

ROOT = Path(__file__).resolve().parents[2]
DEMO_SURVEY = ROOT / "examples" / "survey_demo.json"
PX4_GCS_PORT = 14550  # PX4 SITL instance 0 sends its ground-station link here (from 18570)
PX4_POSCTL = 3  # PX4 custom main mode
HEARTBEAT_WAIT_S = 1.5
HANDOVER_S = 0.045  # two setpoint periods and a margin
FaultKind = Literal["link_loss", "pilot_takeover", "freeze"]
_STREAM_STOPPED = re.compile(r"survey stream stopped: (\w+) \((.*?)\); \d+/\d+ triggers")


@dataclass(frozen=True)
class Fault:
    kind: FaultKind
    seconds: float = 0.0  # link loss / freeze length

    @property
    def name(self) -> str:
        if self.kind == "pilot_takeover":
            return "pilot_takeover"
        return f"{self.kind}_{self.seconds:g}s"


@dataclass(frozen=True)
class FaultOutcome:
    """What happened, seen from outside the daemon (relay) and told by it (recording)."""

    backend: str
    fault: Fault
    stream_reason: str  # the streamer's StopReason value, "?" if the recording lacks it
    stream_detail: str
    daemon_reason: str  # the ABORTING transition's reason ("" if it never aborted)
    aborting_s: float | None  # fault start -> the daemon's ABORTING transition
    detect_s: float | None  # fault start -> the stream stopped (the daemon's recording)
    modes: tuple[str, ...]  # the autopilot's modes from the fault on (its heartbeats)
    hold_after_s: float | None  # fault end -> first HOLD the daemon commanded (relay)
    setpoints_after: int  # setpoints that reached the autopilot after the fault ended
    new_setpoints_after: int  # of those, any but a repeat of the last one before it ended
    last_setpoint_s: float | None  # last setpoint that reached it, relative to the fault end
    final_state: str

    def row(self) -> str:
        detect = "-" if self.detect_s is None else f"{self.detect_s:.2f} s"
        hold = "none" if self.hold_after_s is None else f"+{self.hold_after_s:.2f} s"
        modes = "->".join(self.modes) or "?"
        return (
            f"{self.backend:<4}| {self.fault.name:<16}| stream {self.stream_reason:<18}| "
            f"HOLD cmd {hold:<8}| modes {modes:<26}| setpoints after {self.setpoints_after:>3} "
            f"({self.new_setpoints_after} new) | "
            f"stopped {detect:>7} | {self.stream_detail}"
        )


# -- autopilots ------------------------------------------------------------------------------


@dataclass
class Autopilot:
    name: str
    relay: UdpRelay
    pilot_posctl: Callable[[], None]
    pilot_ready: Callable[[], None] = lambda: None  # before the take-over (sticks live)


@contextlib.contextmanager
def sim_autopilot(daemon_at: Address) -> Iterator[Autopilot]:
    from onboard.sim import SimulatedAutopilot

    with UdpRelay(("127.0.0.1", 0), daemon_at) as relay:
        sim = SimulatedAutopilot(
            local_port=0, target=relay.listen_address, boot_params={"TRIG_MODE": 1}
        )
        sim.start()
        try:
            yield Autopilot("sim", relay, lambda: sim.pilot_switch_mode("POSCTL"))
        finally:
            sim.stop()


class Px4GroundStation:
    """A second MAVLink client on PX4's ground-station link: a pilot with a joystick."""

    def __init__(self, port: int = PX4_GCS_PORT) -> None:
        from pymavlink import mavutil

        self._link = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
        )
        self._sticks = threading.Event()
        self._closed = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None

    def wait_heartbeat(self, timeout_s: float) -> None:
        if self._link.wait_heartbeat(timeout=timeout_s) is None:
            raise TimeoutError(f"no PX4 heartbeat on the ground-station link in {timeout_s:g} s")

    def start_sticks(self) -> None:
        """Centred sticks at 20 Hz from now on (PX4 needs manual control for POSCTL)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._send_sticks, daemon=True)
            self._thread.start()

    def _send_sticks(self) -> None:
        while not self._closed.wait(0.05):
            with self._lock:
                self._link.mav.manual_control_send(1, 0, 0, 500, 0, 0)

    def set_mode_posctl(self, timeout_s: float = 3.0) -> int:
        """MAV_CMD_DO_SET_MODE to POSCTL; returns the MAV_RESULT PX4 acknowledged."""
        with self._lock:
            self._link.mav.command_long_send(1, 1, 176, 0, 1, PX4_POSCTL, 0, 0, 0, 0, 0)
        give_up = time.monotonic() + timeout_s
        while time.monotonic() < give_up:
            ack = self._link.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
            if ack is not None and ack.command == 176:
                return int(ack.result)
        raise TimeoutError("PX4 did not acknowledge DO_SET_MODE POSCTL")

    def close(self) -> None:
        self._closed.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self._link.close()


@contextlib.contextmanager
def px4_autopilot(build: Path, daemon_at: Address) -> Iterator[Autopilot]:
    from onboard.testing.px4_sitl import Px4Sitl

    with Px4Sitl(build, params={"TRIG_MODE": 1}) as px4:
        relay = UdpRelay(("127.0.0.1", px4.mavlink_port), daemon_at)
        gcs = Px4GroundStation()
        relay.start()
        try:
            gcs.wait_heartbeat(10.0)

            def take_over() -> None:
                result = gcs.set_mode_posctl()
                if result != 0:
                    raise RuntimeError(f"PX4 refused POSCTL (MAV_RESULT {result})")

            yield Autopilot("px4", relay, take_over, gcs.start_sticks)
        finally:
            gcs.close()
            relay.close()


# -- the daemon as a process ------------------------------------------------------------------


def _daemon_config(
    path: Path,
    mavlink: Address,
    zenoh_port: int,
    record_dir: Path,
    vehicle: Mapping[str, float] | None = None,
) -> Path:
    settings = "".join(f"{key} = {value!r}\n" for key, value in (vehicle or {}).items())
    path.write_text(
        f'vehicle_id = "fault1"\n[vehicle]\n'
        f'connection_url = "udpin://{mavlink[0]}:{mavlink[1]}"\n{settings}'
        f"[record]\ndirectory = {json.dumps(str(record_dir))}\n"
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{zenoh_port}"]\n'
    )
    return path


def _spawn_daemon(config: Path, log: Path) -> subprocess.Popen[bytes]:
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    with log.open("ab") as out:
        return subprocess.Popen(
            [sys.executable, "-m", "onboard.cli", "daemon", "--config", str(config)],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
        )


def _client(zenoh_port: int, timeout_s: float = 60.0) -> GroundClient:
    give_up = time.monotonic() + timeout_s
    while True:
        client: GroundClient | None = None
        try:
            client = GroundClient([f"tcp/127.0.0.1:{zenoh_port}"], vehicle_id="fault1")
            if client.status(timeout_s=1.0) is not None:
                return client
        except Exception:
            pass
        if client is not None:
            client.close()
        if time.monotonic() > give_up:
            raise TimeoutError("the daemon did not come up on Zenoh")
        time.sleep(0.3)


def _wait(what: str, check: Callable[[], bool], timeout_s: float, poll_s: float = 0.05) -> None:
    give_up = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > give_up:
            raise TimeoutError(f"timed out waiting for {what}")
        time.sleep(poll_s)


def survey_request(path: Path = DEMO_SURVEY, **changes: Any) -> dict[str, Any]:
    request = json.loads(path.read_text())
    request.pop("name", None)
    return {**request, "end_action": "hold", "start": True, **changes}


# -- one fault ---------------------------------------------------------------------------------


def fly_fault(
    backend: str,
    fault: Fault,
    *,
    px4_build: Path | None = None,
    request: dict[str, Any] | None = None,
    fault_at_s: float = 15.0,
    workdir: Path | None = None,
    vehicle_settings: Mapping[str, float] | None = None,
) -> FaultOutcome:
    """Fly ``request`` (the demo survey) and inject ``fault`` ``fault_at_s`` into OFFBOARD."""
    with contextlib.ExitStack() as stack:
        if workdir is None:
            workdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="fault-")))
        daemon_at = ("127.0.0.1", free_port())
        zenoh_port = free_port()
        autopilot = stack.enter_context(_autopilot(backend, px4_build, daemon_at))
        config = _daemon_config(
            workdir / "daemon.toml", daemon_at, zenoh_port, workdir, vehicle_settings
        )
        process = _spawn_daemon(config, workdir / "daemon.log")
        stack.callback(_end_process, process)
        client = _client(zenoh_port)
        stack.callback(client.close)
        mission_id = _submit_when_armable(client, json.dumps(request or survey_request()))
        relay = autopilot.relay
        _wait_for_fault_time(autopilot, fault, fault_at_s)
        started, started_unix = time.monotonic(), time.time()
        ended = _inject(fault, autopilot, process)
        _wait("the mission's end", lambda: _idle(client, mission_id), 120.0 + fault.seconds, 0.5)
        final = client.status(timeout_s=5.0)
        # PX4 reports its mode in a 1 Hz HEARTBEAT (it refuses a faster one): wait for the
        # one after the daemon's last command before reading the modes.
        time.sleep(HEARTBEAT_WAIT_S)
        client.close()
        _end_process(process)
        recording = next(workdir.glob(f"*_{mission_id}.mcap"))
        return _outcome(
            autopilot.name,
            fault,
            relay,
            recording,
            started,
            started_unix,
            ended,
            final.state if final else "?",
        )
    raise AssertionError("unreachable")  # pragma: no cover


def _autopilot(
    backend: str, px4_build: Path | None, daemon_at: Address
) -> contextlib.AbstractContextManager[Autopilot]:
    if backend == "px4":
        if px4_build is None:
            raise ValueError("px4_build: needed for the px4 backend")
        return px4_autopilot(px4_build, daemon_at)
    if backend == "sim":
        return sim_autopilot(daemon_at)
    raise ValueError(f"backend: 'sim' or 'px4', got {backend!r}")


def _wait_for_fault_time(autopilot: Autopilot, fault: Fault, fault_at_s: float) -> None:
    """Until ``fault_at_s`` after the autopilot entered OFFBOARD (a pilot's sticks go live
    a second before the take-over, as a pilot's would)."""
    relay = autopilot.relay
    _wait("OFFBOARD", lambda: any(m == "OFFBOARD" for _, m in relay.autopilot_modes()), 180.0, 0.1)
    offboard_at = next(t for t, m in relay.autopilot_modes() if m == "OFFBOARD")
    if fault.kind == "pilot_takeover":
        _wait(
            "the fault time",
            lambda: time.monotonic() >= offboard_at + fault_at_s - 1.0,
            60.0,
            0.01,
        )
        autopilot.pilot_ready()
    _wait("the fault time", lambda: time.monotonic() >= offboard_at + fault_at_s, 60.0, 0.01)


def _inject(fault: Fault, autopilot: Autopilot, process: subprocess.Popen[bytes]) -> float:
    """Inject ``fault``; returns the monotonic time it ended (link back, process resumed)."""
    if fault.kind == "link_loss":
        begun = autopilot.relay.drop(fault.seconds)
        time.sleep(fault.seconds)
        return begun + fault.seconds
    if fault.kind == "freeze":
        process.send_signal(signal.SIGSTOP)
        time.sleep(fault.seconds)
        process.send_signal(signal.SIGCONT)
        return time.monotonic()
    autopilot.pilot_posctl()
    relay = autopilot.relay
    _wait(
        "the pilot's mode in the heartbeat",
        lambda: relay.autopilot_modes()[-1][1] == "POSCTL",
        5.0,
        0.01,
    )
    return relay.autopilot_modes()[-1][0]


def _submit_when_armable(client: GroundClient, request: str, timeout_s: float = 90.0) -> str:
    """Submit; resubmit while preflight finds the autopilot not armable yet (PX4's estimator
    settles 10-30 s after boot). Returns the mission id of the one that got past preflight."""
    give_up = time.monotonic() + timeout_s
    while True:
        reply = client.submit(request, timeout_s=10.0)
        if not reply.accepted or reply.mission_id is None:
            raise RuntimeError(f"survey refused: {reply}")
        while True:
            status = client.status(timeout_s=5.0)
            if status is None or status.mission_id != reply.mission_id:
                raise RuntimeError(f"mission {reply.mission_id} vanished: {status}")
            if status.state in ("ARMING", "TAKEOFF", "SURVEY"):
                return reply.mission_id
            if status.state in ("IDLE", "REJECTED"):
                break
            time.sleep(0.2)
        if "not armable" not in (status.last_error or "") or time.monotonic() > give_up:
            raise RuntimeError(
                f"mission {reply.mission_id} ended before arming: {status.last_error}"
            )
        time.sleep(2.0)


def _idle(client: GroundClient, mission_id: str | None) -> bool:
    try:
        status = client.status(timeout_s=2.0)
    except Exception:
        return False
    return status is not None and status.state == "IDLE" and status.mission_id == mission_id


def _end_process(process: subprocess.Popen[bytes]) -> None:
    if process.poll() is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        process.send_signal(signal.SIGCONT)
        process.send_signal(signal.SIGTERM)
    try:
        process.wait(timeout=30.0)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait(5.0)


def _outcome(
    backend: str,
    fault: Fault,
    relay: UdpRelay,
    recording_path: Path,
    started: float,
    started_unix: float,
    ended: float,
    final_state: str,
) -> FaultOutcome:
    recording = read_recording(recording_path)
    reason, detail, stopped = "?", "", None
    for message in recording.topic(Topic.EVENTS):
        event = message.decode()
        match = _STREAM_STOPPED.match(event["message"])
        if match:
            reason, detail = match.group(1), match.group(2)
        if event["message"].startswith("setpoint stream stopped: "):
            stopped = event["time"]
    aborting = [
        t for t in (m.decode() for m in recording.topic(Topic.STATE)) if t["to_state"] == "ABORTING"
    ]
    holds = [t for t, mode in relay.mode_commands(since_s=started) if mode == "HOLD"]
    setpoints = relay.messages(Direction.TO_AUTOPILOT, MSG_SET_POSITION_TARGET_LOCAL_NED)
    after = [f for f in setpoints if f.time_s > ended]
    # "New" is a target the daemon had not handed over when the fault ended (its recording:
    # trajectory time past the last one recorded by then, plus the send a SIGSTOP may have
    # caught in MAVSDK's hand-over). Repeats of older targets are MAVSDK's own re-sending.
    ended_unix = started_unix + (ended - started)
    recorded = [m.decode() for m in recording.topic(Topic.SETPOINT)]
    t_limit = max((r["t"] for r in recorded if r["send_time"] <= ended_unix), default=-1.0)
    handed_over = [r["position_ned"] for r in recorded if r["t"] <= t_limit + HANDOVER_S]
    new_after = [
        f
        for f in after
        if not any(
            math.dist(struct.unpack_from("<fff", f.payload, 4), target) < 1e-3
            for target in handed_over[-50:]
        )
    ]
    return FaultOutcome(
        backend=backend,
        fault=fault,
        stream_reason=reason,
        stream_detail=detail,
        daemon_reason=aborting[0]["reason"] if aborting else "",
        aborting_s=aborting[0]["time"] - started_unix if aborting else None,
        detect_s=None if stopped is None else stopped - started_unix,
        modes=tuple(mode for _, mode in relay.autopilot_modes(since_s=started)),
        hold_after_s=holds[0] - ended if holds else None,
        setpoints_after=len(after),
        new_setpoints_after=len(new_after),
        last_setpoint_s=setpoints[-1].time_s - ended if setpoints else None,
        final_state=final_state,
    )
