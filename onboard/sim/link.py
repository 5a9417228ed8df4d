"""The simulated autopilot's MAVLink transport: one UDP socket, MAVLink 2 framing, and
the link-drop fault (no datagram in or out while the link is down).

Like PX4 SITL, it sends from its own port to the offboard API port where MAVSDK listens
(``udpin://``), and answers whoever sends to it.
"""

from __future__ import annotations

import contextlib
import math
import socket
import time
from collections.abc import Callable
from typing import cast

from pymavlink.dialects.v20 import common as mavlink

from onboard.sim.mav import Message, Sender

Address = tuple[str, int]


class _UdpWriter:
    """File-like object for pymavlink: ``write`` sends one datagram to the target."""

    def __init__(self, sock: socket.socket, target: Address, gate: Callable[[], bool]) -> None:
        self._sock = sock
        self._target = target
        self._gate = gate

    def write(self, buf: bytes) -> None:
        if not self._gate():
            return
        with contextlib.suppress(OSError):
            self._sock.sendto(buf, self._target)


def check_addresses(target: Address, local_port: int) -> Address:
    """``target`` as (host, int port); ValueError naming the argument otherwise."""
    if not (isinstance(target, tuple) and len(target) == 2 and isinstance(target[1], int)):
        raise ValueError(f"target must be (host, port), got {target!r}")
    if not 0 < target[1] < 65536:
        raise ValueError(f"target port must be in 1..65535, got {target[1]}")
    if not 0 <= local_port < 65536:
        raise ValueError(f"local_port must be in 0..65535, got {local_port}")
    return (target[0], int(target[1]))


class SimLink:
    """UDP + MAVLink 2 for the simulated autopilot (see the module docstring).

    The link's clock is wall monotonic time since ``open_clock()`` (the autopilot's boot):
    a link drop lasts real seconds, whatever the physics thread manages.
    """

    def __init__(
        self,
        bind_host: str,
        local_port: int,
        target: Address,
        system_id: int,
        component_id: int,
    ) -> None:
        self.target = target
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((bind_host, local_port))
        self.local_port: int = self._sock.getsockname()[1]
        self.started_mono = 0.0
        self._down_until = -math.inf
        writer = _UdpWriter(self._sock, self.target, self.up)
        # pymavlink is untyped; ``Sender`` is the typed view of what we call on it.
        self.tx = cast(
            Sender, mavlink.MAVLink(writer, srcSystem=system_id, srcComponent=component_id)
        )
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True

    def open_clock(self) -> None:
        self.started_mono = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self.started_mono if self.started_mono else 0.0

    def up(self) -> bool:
        return self.now() >= self._down_until

    def drop(self, seconds: float) -> None:
        self._down_until = self.now() + seconds

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._sock.close()

    def parse(self, data: bytes) -> list[Message]:
        """The MAVLink messages in one datagram (corrupt bytes skipped, as PX4 does)."""
        try:
            msgs: list[Message] = self._rx.parse_buffer(data) or []
        except mavlink.MAVError:
            return []
        return [m for m in msgs if m.get_type() != "BAD_DATA"]

    def receive(
        self, timeout: float, stopping: Callable[[], bool], deliver: Callable[[bytes], None]
    ) -> None:
        """Read datagrams until ``timeout`` expires, passing each to ``deliver``; the first
        read blocks, the rest drain. Nothing is delivered while the link is down."""
        deadline = time.monotonic() + timeout
        self._sock.settimeout(max(timeout, 1e-4))
        while True:
            try:
                data, _addr = self._sock.recvfrom(65535)
            except TimeoutError:
                return
            except OSError:
                if not stopping():
                    time.sleep(min(timeout, 0.01))
                return
            if self.up():
                deliver(data)
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            self._sock.settimeout(remaining)
