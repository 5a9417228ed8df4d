"""The daemon speaks systemd's notify protocol as the unit expects (Type=notify, watchdog).

A real AF_UNIX datagram socket stands in for systemd; the daemon runs as a process.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from daemon_harness import make_config, mavlink_port

from onboard.sim import SimulatedAutopilot

pytestmark = pytest.mark.slow


def _messages(sock: socket.socket, seconds: float) -> list[str]:
    out: list[str] = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        sock.settimeout(max(0.01, deadline - time.monotonic()))
        try:
            out.append(sock.recv(4096).decode())
        except TimeoutError:
            break
    return out


def test_ready_only_once_the_autopilot_answers_then_watchdog_then_stopping(tmp_path: Path) -> None:
    config, zenoh_port = make_config(tmp_path)
    port = mavlink_port(config)
    config_file = tmp_path / "onboard.toml"
    config_file.write_text(
        f'vehicle_id = "test1"\n[vehicle]\nconnection_url = "udpin://127.0.0.1:{port}"\n'
        f"connect_timeout_s = 2.0\n[record]\ndirectory = {json.dumps(str(tmp_path))}\n"
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{zenoh_port}"]\n'
    )
    notify_path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(notify_path))
    env = {"NOTIFY_SOCKET": str(notify_path), "WATCHDOG_USEC": "1500000", "PATH": "/usr/bin:/bin"}
    daemon = subprocess.Popen(
        [sys.executable, "-m", "onboard.cli", "daemon", "--config", str(config_file)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    sim = SimulatedAutopilot(local_port=0, target=("127.0.0.1", port))
    try:
        # No autopilot yet: the daemon says why it waits, and is not READY.
        early = _messages(sock, 6.0)
        assert not any("READY=1" in m for m in early), early
        assert any(m.startswith("STATUS=waiting for the autopilot") for m in early), early
        sim.start()
        later = _messages(sock, 8.0)
        ready = [m for m in later if "READY=1" in m]
        assert len(ready) == 1 and "STATUS=IDLE" in ready[0], later
        after_ready = later[later.index(ready[0]) + 1 :]
        assert sum(m == "WATCHDOG=1" for m in after_ready) >= 3  # every 0.5 s at 1.5 s
        assert any(m.startswith("STATUS=IDLE") for m in after_ready)
        daemon.send_signal(signal.SIGTERM)
        assert daemon.wait(timeout=30.0) == 0
        final = _messages(sock, 1.0)
        assert any(m.startswith("STOPPING=1") for m in final), final
    finally:
        if daemon.poll() is None:
            daemon.kill()
        sim.stop()
        sock.close()
