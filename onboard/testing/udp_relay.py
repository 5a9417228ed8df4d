"""A UDP relay between an autopilot and the daemon that can lose the link on command.

Why it exists: link-loss faults must be injected the same way on PX4 SITL and on the
simulator, outside both, so the same bench row means the same fault. The relay sits where
the autopilot sends its MAVLink (``listen``) and forwards to the daemon (``forward_to``);
the daemon answers the relay, the relay answers whoever last sent to ``listen``.

It also taps what it forwards: MAVLink frames are split (v1 and v2, several per datagram)
and every frame's message id, sender and payload is logged with its time, so a test can
ask "did PX4 receive a setpoint after the link came back?" and "what mode did PX4 report?"
without trusting the daemon's own account. Dropped datagrams are counted, never logged.

One thread, ``select`` on two sockets; ``drop(seconds)`` takes effect at once for both
directions.
"""

from __future__ import annotations

import dataclasses
import enum
import select
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

Address = tuple[str, int]

MAVLINK_V1_MAGIC = 0xFE
MAVLINK_V2_MAGIC = 0xFD
MAVLINK_IFLAG_SIGNED = 0x01
MSG_HEARTBEAT = 0
MSG_COMMAND_INT = 75
MSG_COMMAND_LONG = 76
MSG_SET_POSITION_TARGET_LOCAL_NED = 84
MAV_CMD_DO_SET_MODE = 176

#: PX4's custom main modes and AUTO sub-modes (px4_custom_mode.h) in our mode names.
_PX4_MAIN_MODES = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
}
_PX4_AUTO_MODES = {
    1: "READY",
    2: "TAKEOFF",
    3: "HOLD",
    4: "MISSION",
    5: "RETURN_TO_LAUNCH",
    6: "LAND",
    7: "RTGS",
    8: "FOLLOW_ME",
    9: "PRECLAND",
}


class Direction(enum.Enum):
    TO_DAEMON = "to_daemon"  # autopilot -> daemon
    TO_AUTOPILOT = "to_autopilot"  # daemon -> autopilot


@dataclass(frozen=True)
class Frame:
    """One MAVLink frame as forwarded (payload zero-padded to ``min_payload`` bytes)."""

    time_s: float  # monotonic
    direction: Direction
    sysid: int
    compid: int
    msgid: int
    payload: bytes


def mavlink_frames(datagram: bytes, min_payload: int = 40) -> Iterator[tuple[int, int, int, bytes]]:
    """``(sysid, compid, msgid, payload)`` of each MAVLink v1/v2 frame in ``datagram``.

    MAVLink 2 trims trailing zero bytes of a payload; they are put back (up to
    ``min_payload``) so fields can be unpacked at their fixed offsets. Bytes that are not
    a frame end the scan: the relay forwards the datagram anyway, it only taps less.
    """
    i = 0
    n = len(datagram)
    while i + 8 <= n:
        magic = datagram[i]
        length = datagram[i + 1]
        if magic == MAVLINK_V2_MAGIC:
            if i + 10 > n:
                return
            signed = datagram[i + 2] & MAVLINK_IFLAG_SIGNED
            size = 10 + length + 2 + (13 if signed else 0)
            sysid, compid = datagram[i + 5], datagram[i + 6]
            msgid = int.from_bytes(datagram[i + 7 : i + 10], "little")
            payload = datagram[i + 10 : i + 10 + length]
        elif magic == MAVLINK_V1_MAGIC:
            size = 6 + length + 2
            sysid, compid, msgid = datagram[i + 3], datagram[i + 4], datagram[i + 5]
            payload = datagram[i + 6 : i + 6 + length]
        else:
            return
        if i + size > n:
            return
        yield sysid, compid, msgid, payload.ljust(min_payload, b"\0")
        i += size


def px4_mode(heartbeat_payload: bytes) -> str | None:
    """PX4's flight mode from a HEARTBEAT payload (None when not a PX4 custom mode)."""
    custom_mode, _type, autopilot, base_mode = struct.unpack_from("<IBBB", heartbeat_payload)
    if autopilot != 12 or not base_mode & 1:  # MAV_AUTOPILOT_PX4, CUSTOM_MODE_ENABLED
        return None
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    if main == 4:
        return _PX4_AUTO_MODES.get(sub, f"AUTO_{sub}")
    return _PX4_MAIN_MODES.get(main, f"MAIN_{main}")


def command_id(command_payload: bytes) -> int:
    """The MAV_CMD of a COMMAND_LONG or COMMAND_INT payload (both keep it at byte 28)."""
    return int(struct.unpack_from("<H", command_payload, 28)[0])


def set_mode_target(command_payload: bytes) -> str | None:
    """The PX4 mode a COMMAND_LONG MAV_CMD_DO_SET_MODE asks for (None for other commands)."""
    if command_id(command_payload) != MAV_CMD_DO_SET_MODE:
        return None
    base, main, sub = struct.unpack_from("<fff", command_payload, 0)
    if not int(base) & 1:
        return None
    if int(main) == 4:
        return _PX4_AUTO_MODES.get(int(sub), f"AUTO_{int(sub)}")
    return _PX4_MAIN_MODES.get(int(main), f"MAIN_{int(main)}")


@dataclass
class Counters:
    forwarded: int = 0
    dropped: int = 0


class UdpRelay:
    """``with UdpRelay(listen, forward_to) as relay: relay.drop(2.0)``; see the module doc."""

    def __init__(
        self,
        listen: Address,
        forward_to: Address,
        *,
        clock: Callable[[], float] = time.monotonic,
        tap: bool = True,
    ) -> None:
        self.forward_to = forward_to
        self._clock = clock
        self._tap = tap
        self._autopilot_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._daemon_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._autopilot_side.bind(listen)
            self._daemon_side.bind((forward_to[0], 0))
        except OSError:
            self.close()
            raise
        self.autopilot_peer: Address | None = None
        self.counters = {d: Counters() for d in Direction}
        self.frames: list[Frame] = []
        self.drops: list[tuple[float, float]] = []  # (start, end) monotonic
        self._drop_until = -1.0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def listen_address(self) -> Address:
        host, port = self._autopilot_side.getsockname()[:2]
        return str(host), int(port)

    # -- faults ------------------------------------------------------------------------

    def drop(self, seconds: float) -> float:
        """Lose every datagram, both ways, for ``seconds`` from now; returns the start time."""
        if not seconds > 0.0:
            raise ValueError(f"seconds: must be > 0, got {seconds}")
        now = self._clock()
        with self._lock:
            self._drop_until = max(self._drop_until, now + seconds)
            self.drops.append((now, now + seconds))
        return now

    def dropping(self, now: float | None = None) -> bool:
        with self._lock:
            return (self._clock() if now is None else now) < self._drop_until

    # -- what went through ---------------------------------------------------------------

    def messages(
        self, direction: Direction, msgid: int, since_s: float = -float("inf")
    ) -> list[Frame]:
        with self._lock:
            frames = list(self.frames)
        return [
            f
            for f in frames
            if f.direction is direction and f.msgid == msgid and f.time_s >= since_s
        ]

    def autopilot_modes(self, since_s: float = -float("inf")) -> list[tuple[float, str]]:
        """PX4 mode changes seen in the autopilot's HEARTBEATs (component 1), in order."""
        changes: list[tuple[float, str]] = []
        for frame in self.messages(Direction.TO_DAEMON, MSG_HEARTBEAT):
            if frame.compid != 1:
                continue
            mode = px4_mode(frame.payload)
            if mode is not None and (not changes or changes[-1][1] != mode):
                changes.append((frame.time_s, mode))
        before = [c for c in changes if c[0] < since_s][-1:]
        return before + [c for c in changes if c[0] >= since_s]

    def mode_commands(self, since_s: float = -float("inf")) -> list[tuple[float, str]]:
        """Modes the daemon asked for with MAV_CMD_DO_SET_MODE, in order."""
        asked = []
        for frame in self.messages(Direction.TO_AUTOPILOT, MSG_COMMAND_LONG, since_s):
            mode = set_mode_target(frame.payload)
            if mode is not None:
                asked.append((frame.time_s, mode))
        return asked

    # -- life cycle ----------------------------------------------------------------------

    def start(self) -> UdpRelay:
        if self._thread is not None:
            raise RuntimeError("relay already started")
        self._thread = threading.Thread(target=self._run, name="udp-relay", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._autopilot_side.close()
        self._daemon_side.close()

    def __enter__(self) -> UdpRelay:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _run(self) -> None:
        sockets = [self._autopilot_side, self._daemon_side]
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select(sockets, [], [], 0.05)
            except (OSError, ValueError):  # closed under us
                return
            for sock in ready:
                try:
                    datagram, source = sock.recvfrom(65535)
                except OSError:
                    continue
                if sock is self._autopilot_side:
                    self.autopilot_peer = (str(source[0]), int(source[1]))
                    self._forward(datagram, Direction.TO_DAEMON, self._daemon_side, self.forward_to)
                elif self.autopilot_peer is not None:
                    self._forward(
                        datagram, Direction.TO_AUTOPILOT, self._autopilot_side, self.autopilot_peer
                    )

    def _forward(
        self, datagram: bytes, direction: Direction, out: socket.socket, to: Address
    ) -> None:
        now = self._clock()
        counters = self.counters[direction]
        if self.dropping(now):
            counters.dropped += 1
            return
        # Tapped and counted before it is sent, so whoever receives it can already ask.
        frames = (
            [Frame(now, direction, s, c, m, p) for s, c, m, p in mavlink_frames(datagram)]
            if self._tap
            else []
        )
        with self._lock:
            self.frames.extend(frames)
            counters.forwarded += 1
        try:
            out.sendto(datagram, to)
        except OSError:  # nobody listening (yet): UDP loses it, as a radio would
            with self._lock:
                counters.forwarded -= 1
                counters.dropped += 1
                if frames:
                    del self.frames[-len(frames) :]


def counters_snapshot(relay: UdpRelay) -> dict[str, dict[str, int]]:
    """The relay's counters as plain data (for a bench line)."""
    return {d.value: dataclasses.asdict(c) for d, c in relay.counters.items()}
