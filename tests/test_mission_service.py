"""The service's watchdog: WATCHDOG=1 while the loop turns and a live stream keeps its
beat; withheld while the stream stalls; the status line names the mission."""

from __future__ import annotations

import asyncio
from collections.abc import Mapping
from dataclasses import dataclass, field

from mission_fakes import VirtualClock

from onboard.service.notify import SystemdNotifier
from onboard.service.watchdog import watchdog


class RecordingNotifier(SystemdNotifier):
    """What would be sent to systemd, with its virtual send time."""

    def __init__(self, clock: VirtualClock, environ: Mapping[str, str]) -> None:
        super().__init__(environ)
        self.clock = clock
        self.sent: list[tuple[float, dict[str, str | int]]] = []

    def notify(self, **fields: str | int) -> bool:
        self.sent.append((self.clock.monotonic(), fields))
        return True

    def beats(self, start: float, end: float) -> int:
        return sum(1 for t, f in self.sent if start < t <= end and f.get("watchdog") == 1)


@dataclass
class _Streamer:
    sent: int = 0
    stopped: asyncio.Event = field(default_factory=asyncio.Event)


@dataclass
class _Daemon:
    clock: VirtualClock
    streamer: _Streamer | None = None
    line: str = "SURVEY m1 2/4"

    def status_line(self) -> str:
        return self.line


async def test_watchdog_is_withheld_while_the_stream_stalls_and_resumes_after() -> None:
    clock = VirtualClock(start=0.0)
    notifier = RecordingNotifier(clock, {"WATCHDOG_USEC": "300000"})  # beat every 0.1 s
    daemon = _Daemon(clock, _Streamer())
    streamer = daemon.streamer
    assert streamer is not None

    def tick(until: float) -> None:
        t = clock.monotonic()
        while t < until:
            t += 0.02
            clock.call_at(t, lambda: setattr(streamer, "sent", streamer.sent + 1))

    tick(1.0)  # 0-1 s: 50 Hz setpoints; 1-2 s: nothing (the stream stalls); 2-3 s: stopped
    clock.call_at(2.0, streamer.stopped.set)
    task = asyncio.get_running_loop().create_task(watchdog(daemon, notifier))  # type: ignore[arg-type]
    while clock.monotonic() < 3.0:
        await asyncio.sleep(0)
    task.cancel()
    await asyncio.wait({task})
    assert notifier.beats(0.0, 1.0) >= 9
    assert notifier.beats(1.11, 2.0) == 0  # a beat late in the first second may still pass
    assert notifier.beats(2.0, 3.0) >= 9  # a stopped stream is no stall
    statuses = [f["status"] for _t, f in notifier.sent if "status" in f]
    assert statuses and set(statuses) == {"SURVEY m1 2/4"}


async def test_without_a_watchdog_interval_nothing_is_sent() -> None:
    clock = VirtualClock(start=0.0)
    notifier = RecordingNotifier(clock, {})
    await asyncio.wait_for(watchdog(_Daemon(clock), notifier), 1.0)  # type: ignore[arg-type]
    assert notifier.sent == []
