"""What the ground-station commands (submit, status, abort) share: where the drone is."""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from onboard.comms.messages import Status

if TYPE_CHECKING:
    from onboard.comms.client import GroundClient

#: States after which a mission is over (the daemon is back to IDLE).
FINAL_STATES = frozenset({"IDLE"})


def add_ground_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicle", default="drone1", help="vehicle id (default drone1)")
    parser.add_argument(
        "--connect",
        action="append",
        default=None,
        help="Zenoh endpoint of the drone or a router (repeatable; default tcp/127.0.0.1:7447)",
    )
    parser.add_argument("--timeout", type=float, default=5.0, help="query timeout, seconds")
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


def follow(
    subscribe: Callable[[Callable[[Status], None]], None],
    mission_id: str,
    *,
    timeout_s: float,
    out: Callable[[str], None] = print,
) -> Status | None:
    """Print the mission's progress until it is over; its final status, or None on timeout."""
    last: list[Status] = []
    seen_active = [False]

    def on_status(status: Status) -> None:
        last.append(status)

    subscribe(on_status)
    deadline = time.monotonic() + timeout_s
    shown = ""
    while time.monotonic() < deadline:
        time.sleep(0.2)
        if not last:
            continue
        status = last[-1]
        del last[:-1]
        mine = status.mission_id == mission_id
        if mine and status.state not in FINAL_STATES:
            seen_active[0] = True
        line = describe(status)
        if line != shown and (mine or seen_active[0]):
            out(line)
            shown = line
        over = status.state in FINAL_STATES and (seen_active[0] or mine)
        if over:
            return status
    print(f"gave up following mission {mission_id} after {timeout_s:g} s", file=sys.stderr)
    return None
