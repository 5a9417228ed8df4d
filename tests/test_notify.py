"""The notify protocol, against a real AF_UNIX datagram socket as systemd would hold it."""

from __future__ import annotations

import os
import socket
from pathlib import Path

from onboard.service.notify import SystemdNotifier


def _listener(path: Path) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(2.0)
    return sock


def test_ready_status_watchdog_and_stopping_reach_the_socket(tmp_path: Path) -> None:
    path = tmp_path / "notify.sock"
    with _listener(path) as sock:
        notifier = SystemdNotifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "4000000"})
        assert notifier.enabled
        assert notifier.watchdog_interval_s == 4.0
        assert notifier.ready("IDLE: vehicle connected, zenoh up")
        assert sock.recv(4096) == b"READY=1\nSTATUS=IDLE: vehicle connected, zenoh up"
        assert notifier.watchdog()
        assert sock.recv(4096) == b"WATCHDOG=1"
        assert notifier.status("SURVEY 3/12")
        assert sock.recv(4096) == b"STATUS=SURVEY 3/12"
        assert notifier.stopping("SIGTERM: holding, closing recording")
        assert sock.recv(4096) == b"STOPPING=1\nSTATUS=SIGTERM: holding, closing recording"
        notifier.close()


def test_abstract_socket_address() -> None:
    name = f"onboard-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(b"\0" + name.encode())
    sock.settimeout(2.0)
    with sock:
        notifier = SystemdNotifier({"NOTIFY_SOCKET": "@" + name})
        assert notifier.ready("up")
        assert sock.recv(4096).startswith(b"READY=1")


def test_outside_systemd_every_call_is_a_quiet_no_op(tmp_path: Path) -> None:
    notifier = SystemdNotifier({})
    assert not notifier.enabled
    assert notifier.watchdog_interval_s is None
    assert notifier.ready("x") is False
    # A socket that went away must not raise into the flight code.
    gone = SystemdNotifier({"NOTIFY_SOCKET": str(tmp_path / "gone.sock")})
    assert gone.watchdog() is False


def test_watchdog_meant_for_another_process_is_ignored() -> None:
    notifier = SystemdNotifier({"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"})
    assert notifier.watchdog_interval_s is None
