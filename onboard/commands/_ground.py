"""What the ground-station commands (submit, status, abort) share: where the drone is."""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import time
from collections.abc import Callable
from typing import IO, TYPE_CHECKING, Any, Protocol

from onboard.comms.messages import Status

if TYPE_CHECKING:
    from onboard.comms.client import GroundClient

#: States after which a mission is over (the daemon is back to IDLE).
FINAL_STATES = frozenset({"IDLE"})


def zenoh_endpoint(text: str) -> str:
    """``--connect``'s type: Zenoh's ``<protocol>/<address>`` (zenoh itself raised a
    ValueError traceback on ``garbage``)."""
    if not re.fullmatch(r"[a-z][a-z0-9-]*/\S+", text):
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a Zenoh endpoint <protocol>/<address>, e.g. tcp/192.168.1.20:7447"
        )
    return text


def positive_seconds(text: str) -> float:
    """``--timeout``'s type: finite and > 0 (a negative one was a traceback)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds > 0, got {text}")
    return value


def add_ground_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicle", default="drone1", help="vehicle id (default drone1)")
    parser.add_argument(
        "--connect",
        action="append",
        default=None,
        type=zenoh_endpoint,
        help="Zenoh endpoint of the drone or a router (repeatable; default tcp/127.0.0.1:7447)",
    )
    parser.add_argument(
        "--timeout", type=positive_seconds, default=5.0, help="query timeout, seconds"
    )
    parser.add_argument(
        "--credentials",
        default=os.environ.get("ONBOARD_CREDENTIALS"),
        help="user:password file for a drone with access control on (or $ONBOARD_CREDENTIALS)",
    )


def open_client(args: argparse.Namespace) -> GroundClient:
    """A ground session to the drone named by the common arguments.

    Raises ``ClientError`` (unreachable, refused) or ``ConfigError`` (credentials file).
    """
    from onboard.comms.client import GroundClient
    from onboard.comms.zenoh_config import Credentials

    credentials = Credentials.from_file(args.credentials) if args.credentials else None
    return GroundClient(
        endpoints(args), vehicle_id=args.vehicle, timeout_s=args.timeout, credentials=credentials
    )


def endpoints(args: argparse.Namespace) -> list[str]:
    return list(args.connect or ["tcp/127.0.0.1:7447"])


def describe(status: Status) -> str:
    parts = [status.state]
    if status.mission_id:
        parts.append(status.mission_id)
    if status.viewpoints:
        parts.append(f"viewpoint {status.viewpoint}/{status.viewpoints}")
    if status.state == "SURVEY":
        parts.append(f"{100 * status.progress:.0f} %")
        if status.eta_s is not None:
            parts.append(f"ETA {status.eta_s:.0f} s")
    if status.message:
        parts.append(f"({status.message})")
    if status.last_error:
        parts.append(f"last error: {status.last_error}")
    return "  ".join(parts)


def status_table(status: Status, *, now: float | None = None) -> str:
    """``onboard status`` as a short two-column table, one fact a line."""
    age = (time.time() if now is None else now) - status.time
    rows = [
        ("vehicle", status.vehicle_id),
        ("state", status.state),
        ("mission", status.mission_id or "-"),
        ("viewpoint", f"{status.viewpoint}/{status.viewpoints}" if status.viewpoints else "-"),
        ("progress", f"{100 * status.progress:.0f} %" if status.state == "SURVEY" else "-"),
        ("ETA", f"{status.eta_s:.0f} s" if status.eta_s is not None else "-"),
        ("recording", status.recording or "-"),
        ("message", status.message or "-"),
        ("last error", status.last_error or "-"),
        ("as of", f"{age:.1f} s ago" if age >= 0 else "now"),
    ]
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


class StatusView(Protocol):
    """How ``follow`` shows the mission's progress: plain lines, or a progress bar."""

    def update(self, status: Status) -> None: ...

    def close(self) -> None: ...


class PlainLines:
    """One line per change: for logs, pipes and scripts (``describe`` of each status)."""

    def __init__(self, out: Callable[[str], None] = print) -> None:
        self._out = out
        self._shown = ""

    def update(self, status: Status) -> None:
        line = describe(status)
        if line != self._shown:
            self._out(line)
            self._shown = line

    def close(self) -> None:
        pass


class ProgressBar:
    """A live bar on a terminal: viewpoint i/N, ETA and state; each state change stays
    printed above it, so the scroll-back tells the mission's story."""

    def __init__(self, console: Any = None) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn

        self._progress = Progress(
            TextColumn("{task.fields[state]:<10}"),
            BarColumn(),
            TextColumn("viewpoint {task.completed:.0f}/{task.total:.0f}"),
            TextColumn("ETA {task.fields[eta]}"),
            console=console or Console(),
            transient=False,
        )
        self._task = self._progress.add_task("mission", total=1, state="", eta="-")
        self._state = ""
        self._progress.start()

    def update(self, status: Status) -> None:
        if status.state != self._state:
            self._progress.console.print(describe(status))
            self._state = status.state
        self._progress.update(
            self._task,
            total=max(1, status.viewpoints),
            completed=status.viewpoint,
            state=status.state,
            eta=f"{status.eta_s:.0f} s" if status.eta_s is not None else "-",
        )
        self._progress.refresh()  # now, not at the next tick: a status comes at most 5/s

    def close(self) -> None:
        self._progress.stop()


def status_view(stream: IO[str]) -> StatusView:
    """A progress bar when ``stream`` is a terminal, plain lines otherwise."""
    if stream.isatty():
        from rich.console import Console

        return ProgressBar(Console(file=stream))
    return PlainLines(lambda line: print(line, file=stream, flush=True))


def follow(
    subscribe: Callable[[Callable[[Status], None]], None],
    mission_id: str,
    *,
    timeout_s: float,
    out: Callable[[str], None] = print,
    view: StatusView | None = None,
) -> Status | None:
    """Show the mission's progress until it is over; its final status, or None on timeout."""
    view = view if view is not None else PlainLines(out)
    last: list[Status] = []
    seen_active = False
    subscribe(last.append)
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            time.sleep(0.2)
            if not last:
                continue
            status = last[-1]
            del last[:-1]
            mine = status.mission_id == mission_id
            if mine and status.state not in FINAL_STATES:
                seen_active = True
            if mine or seen_active:
                view.update(status)
            if status.state in FINAL_STATES and (seen_active or mine):
                return status
    finally:
        view.close()
    print(f"gave up following mission {mission_id} after {timeout_s:g} s", file=sys.stderr)
    return None


def connect_when_up(endpoint: str, vehicle_id: str, deadline: float) -> GroundClient | None:
    """A client of the daemon at ``endpoint`` once it answers a status query (it opens
    Zenoh only once its autopilot answers), retried until the monotonic ``deadline``."""
    from onboard.comms.client import ClientError, GroundClient

    while time.monotonic() < deadline:
        try:
            client = GroundClient([endpoint], vehicle_id=vehicle_id, mode="client", timeout_s=5.0)
        except ClientError:
            time.sleep(0.5)
            continue
        try:
            if client.status(timeout_s=2.0) is not None:
                return client
        except ClientError:
            pass
        client.close()
        time.sleep(0.5)
    return None
