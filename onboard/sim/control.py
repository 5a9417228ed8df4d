"""A small JSON-lines-over-UDP control socket so another process can inject faults.

One datagram = one JSON object; every request gets one JSON reply to its sender:
``{"fault": "drop_link", "seconds": 2}``, ``{"fault": "refuse_offboard", "on": true}``,
``{"fault": "pilot_switch_mode", "mode": "POSCTL"}``,
``{"fault": "wind", "mean_ned": [..], "gust_ned": [..], "gust_start_s": .., "gust_duration_s": ..}``,
``{"fault": "battery", "percent": 15}``, ``{"fault": "camera_silent", "on": true}``,
``{"fault": "refuse_arming", "reason": "..."}`` (``null`` clears), ``{"fault": "stall_takeoff", "on": true}``,
``{"query": "snapshot"}``. Replies are ``{"ok": true, ...}`` or ``{"ok": false, "error": ...}``.
Loopback only: it is a test and demo hook, not a ground-station link.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import socket
import threading
from typing import Any  # JSON values: their types are whatever the request sent

from onboard.sim.autopilot import SimulatedAutopilot
from onboard.sim.faults import DEFAULT_ARMING_REFUSAL


def _jsonable(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {k: _jsonable(v) for k, v in dataclasses.asdict(value).items()}
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _vec(req: dict[str, Any], key: str) -> tuple[float, float, float]:
    raw = req.get(key, [0.0, 0.0, 0.0])
    if not (isinstance(raw, list) and len(raw) == 3):
        raise ValueError(f"{key} must be a list of 3 numbers")
    return (float(raw[0]), float(raw[1]), float(raw[2]))


def apply_request(sim: SimulatedAutopilot, req: dict[str, Any]) -> dict[str, Any]:
    """Carry out one control request; returns the reply (never raises on bad input)."""
    try:
        if req.get("query") == "snapshot":
            return {"ok": True, "snapshot": _jsonable(sim.snapshot())}
        fault = req.get("fault")
        if fault == "drop_link":
            sim.drop_link(float(req["seconds"]))
        elif fault == "refuse_offboard":
            sim.refuse_offboard(bool(req.get("on", True)))
        elif fault == "pilot_switch_mode":
            sim.pilot_switch_mode(str(req.get("mode", "POSCTL")))
        elif fault == "wind":
            sim.set_wind(
                mean_ned=_vec(req, "mean_ned"),
                gust_ned=_vec(req, "gust_ned"),
                gust_start_s=float(req.get("gust_start_s", math.inf)),
                gust_duration_s=float(req.get("gust_duration_s", 0.0)),
            )
        elif fault == "battery":
            sim.set_battery_percent(float(req["percent"]))
        elif fault == "camera_silent":
            sim.camera_silent(bool(req.get("on", True)))
        elif fault == "refuse_arming":
            reason = req.get("reason", DEFAULT_ARMING_REFUSAL)
            sim.refuse_arming(None if reason is None else str(reason))
        elif fault == "stall_takeoff":
            sim.stall_takeoff(bool(req.get("on", True)))
        else:
            return {"ok": False, "error": f"unknown request {req!r}"}
    except KeyError as exc:
        return {"ok": False, "error": f"missing field {exc.args[0]!r}"}
    except (TypeError, ValueError) as exc:
        return {"ok": False, "error": str(exc)}
    return {"ok": True}


class ControlServer:
    """Serves ``apply_request`` on a loopback UDP port in a daemon thread."""

    def __init__(self, sim: SimulatedAutopilot, port: int = 0, host: str = "127.0.0.1") -> None:
        self._sim = sim
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, port))
        self._sock.settimeout(0.2)
        self.port: int = self._sock.getsockname()[1]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="px4-sim-control", daemon=True)

    def start(self) -> ControlServer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        with contextlib.suppress(OSError):
            self._sock.close()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                req = json.loads(data.decode("utf-8"))
                if not isinstance(req, dict):
                    raise ValueError("request must be a JSON object")
                reply = apply_request(self._sim, req)
            except (UnicodeDecodeError, ValueError) as exc:
                reply = {"ok": False, "error": f"bad request: {exc}"}
            with contextlib.suppress(OSError):
                self._sock.sendto(json.dumps(reply).encode("utf-8"), addr)
