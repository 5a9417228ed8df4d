"""``onboard demo``: the whole system on the embedded defaults, as a newcomer first sees it.

It starts the simulated autopilot and the daemon as separate processes (as on the drone:
PX4 on one side, the companion computer on the other), submits a real-sized survey over
Zenoh as a ground station would, follows it to the end, prints a one-screen summary of the
recording, and stops everything it started, whatever happens.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from onboard.config import REPO_CONFIG_DIR
from onboard.testing.ports import free_port

if TYPE_CHECKING:
    from onboard.comms.messages import Status

EXAMPLE = REPO_CONFIG_DIR.parent / "examples" / "survey_demo.json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--request", default=str(EXAMPLE), help="SurveyRequest JSON to fly")
    parser.add_argument(
        "--out", default="recordings", help="directory for the MCAP file and report"
    )
    parser.add_argument("--timeout", type=float, default=600.0, help="give up after, seconds")


def _spawn(name: str, argv: list[str], log_path: Path) -> subprocess.Popen[bytes]:
    log = log_path.open("wb")
    print(f"[demo] starting {name} (log: {log_path})")
    return subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(name: str, process: subprocess.Popen[bytes], grace_s: float) -> None:
    if process.poll() is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGTERM)
    try:
        process.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        print(f"[demo] {name} did not stop in {grace_s:g} s: killing it", file=sys.stderr)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=5.0)


@dataclass(frozen=True)
class _Ports:
    mavlink: int
    """Where the daemon listens for the autopilot's MAVLink."""
    sim: int
    """The simulator's own UDP port."""
    zenoh: int


class _DemoFailed(Exception):
    """The demo cannot go on; the message says why (printed as ``[demo] ...``)."""


def _write_config(path: Path, ports: _Ports, out: Path) -> Path:
    path.write_text(
        "\n".join(
            [
                'vehicle_id = "demo"',
                "[vehicle]",
                f'connection_url = "udpin://127.0.0.1:{ports.mavlink}"',
                "[record]",
                f"directory = {json.dumps(str(out))}",
                "[zenoh]",
                f'listen = ["tcp/127.0.0.1:{ports.zenoh}"]',
                "",
            ]
        )
    )
    return path


def _start(
    ports: _Ports,
    config_path: Path,
    workdir: Path,
    processes: list[tuple[str, subprocess.Popen[bytes], float]],
) -> None:
    """The simulator, then the daemon, each into ``processes`` as soon as it runs (in
    stopping order, with its grace time), so whatever started is stopped."""
    python = sys.executable
    sim = _spawn(
        "simulated PX4 autopilot",
        [
            python,
            "-m",
            "onboard.cli",
            "sim",
            "--target",
            f"127.0.0.1:{ports.mavlink}",
            "--local-port",
            str(ports.sim),
            "--param",
            "TRIG_MODE=1",
        ],
        workdir / "sim.log",
    )
    processes.append(("simulator", sim, 10.0))
    daemon = _spawn(
        "onboard daemon",
        [python, "-m", "onboard.cli", "daemon", "--config", str(config_path)],
        workdir / "daemon.log",
    )
    processes.insert(0, ("daemon", daemon, 60.0))


def _fly(request_path: Path, ports: _Ports, workdir: Path, deadline: float) -> Status | None:
    """Submit the survey as a ground station would and follow it to its end."""
    from onboard.commands._ground import connect_when_up, follow

    client = connect_when_up(
        f"tcp/127.0.0.1:{ports.zenoh}", "demo", min(deadline, time.monotonic() + 60.0)
    )
    if client is None:
        raise _DemoFailed(f"the daemon did not come up; see its log: {workdir / 'daemon.log'}")
    with client:
        request = json.loads(request_path.read_text())
        request["start"] = True
        print(f"[demo] submitting {request_path.name} as a ground station would")
        reply = client.submit(json.dumps(request))
        if not reply.accepted:
            assert reply.error is not None
            raise _DemoFailed(
                f"refused ({reply.error.code}) {reply.error.field}: {reply.error.message}"
            )
        print(f"[demo] accepted: mission {reply.mission_id}")
        return follow(
            client.subscribe_status,
            reply.mission_id or "",
            timeout_s=max(1.0, deadline - time.monotonic()),
            out=lambda line: print(f"[demo] {line}"),
        )


def _report(recording: Path, out: Path) -> bool:
    """The report and the geotags of the flight, summarised; False without geotags."""
    from onboard.analysis import analyze_to_dir, summary_lines
    from onboard.analysis.geotags import GeotagError, write_geotags_for_recording

    report = analyze_to_dir(recording, out / "report")
    for line in summary_lines(report.analysis):
        print(f"[demo] {line}")
    print(f"[demo] report: {report.markdown_path}")
    try:
        tags = write_geotags_for_recording(recording, out / "report")
    except GeotagError as error:
        print(f"[demo] no geotags: {error}", file=sys.stderr)
        return False
    print(f"[demo] geotags: {tags.summary}")
    return True


def run(args: argparse.Namespace) -> int:
    from onboard.comms.client import ClientError

    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    ports = _Ports(mavlink=free_port(), sim=free_port(), zenoh=free_port())
    workdir = Path(tempfile.mkdtemp(prefix="onboard-demo-"))
    config_path = _write_config(workdir / "onboard.toml", ports, out)
    processes: list[tuple[str, subprocess.Popen[bytes], float]] = []
    started = time.monotonic()
    try:
        _start(ports, config_path, workdir, processes)
        final = _fly(Path(args.request), ports, workdir, started + args.timeout)
    except _DemoFailed as error:
        print(f"[demo] {error}", file=sys.stderr)
        return 1
    except ClientError as error:
        print(f"[demo] ground link failed: {error}", file=sys.stderr)
        return 1
    finally:
        for name, process, grace in processes:
            _stop(name, process, grace)
    if final is None or not final.recording:
        print(f"[demo] no finished mission; logs in {workdir}", file=sys.stderr)
        return 1
    print(f"[demo] recording: {final.recording}")
    if not _report(Path(final.recording), out):
        return 1
    print(f"[demo] done in {time.monotonic() - started:.0f} s; logs in {workdir}")
    return 0 if not final.last_error else 1
