"""A ground station that submits one survey to a running daemon and waits for its end.

The PX4 harnesses (the mission-mode comparison, the twin demo flight) fly the daemon as a
user would: over Zenoh, with the request's ``start`` set, following ``status`` until the
mission is over, with the same config. One routine for both, so they measure the same
thing.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from onboard.comms.messages import Status


def write_daemon_config(
    out: Path,
    *,
    vehicle_id: str,
    connection_url: str,
    zenoh_port: int,
    planner: Sequence[str] = (),
) -> Path:
    """``onboard daemon``'s config as a user writes it for PX4 (the autopilot fires the
    camera: ``TRIG_MODE`` 1, backend mavlink-autopilot), recording into ``out``;
    ``planner`` lines (``key = value``) go under ``[planner]``. Its path."""
    path = out / "onboard.toml"
    lines = [
        f"vehicle_id = {json.dumps(vehicle_id)}",
        "[vehicle]",
        f"connection_url = {json.dumps(connection_url)}",
        "health_timeout_s = 90.0",
        "[camera]",
        'backend = "mavlink-autopilot"',
        "[record]",
        f"directory = {json.dumps(str(out))}",
        "[zenoh]",
        f'listen = ["tcp/127.0.0.1:{zenoh_port}"]',
        *(["[planner]", *planner] if planner else []),
        "",
    ]
    path.write_text("\n".join(lines))
    return path


def submit_and_follow(
    endpoint: str,
    vehicle_id: str,
    request: dict[str, Any],
    *,
    up_within_s: float,
    timeout_s: float,
    daemon_log: Path,
) -> Status | None:
    """Submit ``request`` (flown at once) and follow it; the last status, None on time-out.

    Raises RuntimeError, with the tail of ``daemon_log``, when the daemon does not come up
    within ``up_within_s`` or refuses the request.
    """
    from onboard.commands._ground import connect_when_up, follow

    client = connect_when_up(endpoint, vehicle_id, time.monotonic() + up_within_s)
    if client is None:
        tail = daemon_log.read_text(errors="replace")[-800:] if daemon_log.exists() else ""
        raise RuntimeError(f"the daemon did not come up ({daemon_log}):\n{tail}")
    with client:
        reply = client.submit(json.dumps({**request, "start": True}))
        if not reply.accepted:
            raise RuntimeError(f"the daemon refused the request: {reply.error}")
        return follow(
            client.subscribe_status,
            reply.mission_id or "",
            timeout_s=timeout_s,
            out=lambda line: None,
        )
