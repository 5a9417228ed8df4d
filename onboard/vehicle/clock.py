"""Clocks for the 50 Hz loop and the trigger schedule.

The streamer, the stop rules and the triggers take a clock instead of calling
``time.monotonic`` so their timing rules are tested deterministically (trio's MockClock
idea) and flown with the real monotonic clock.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import math
import time
from collections.abc import Callable


class MonotonicClock:
    """``time.monotonic`` (also asyncio's loop clock on Linux), with a precise wake-up.

    asyncio wakes from a sleep up to a millisecond late (epoll rounds timeouts up to whole
    milliseconds) plus whatever the loop was busy with; at 50 Hz that is most of PX4's
    jitter budget. So the loop sleeps until ``spin_s`` before the deadline and spins the
    rest on the clock: at most ``spin_s`` of CPU per period, for sub-millisecond timing.
    ``spin_s = 0`` sleeps only.
    """

    def __init__(self, spin_s: float = 0.0015) -> None:
        if not (math.isfinite(spin_s) and 0.0 <= spin_s <= 0.01):
            raise ValueError(f"spin_s: must be in [0, 0.01] s, got {spin_s}")
        self.spin_s = spin_s

    def monotonic(self) -> float:
        return time.monotonic()

    async def sleep_until(self, deadline: float) -> None:
        delay = deadline - time.monotonic() - self.spin_s
        if delay > 0.0:
            await asyncio.sleep(delay)
        else:
            await asyncio.sleep(0)  # always yield, so a late loop cannot starve the others
        while time.monotonic() < deadline:
            pass


class ManualClock:
    """Virtual time for tests: when every task is waiting, time jumps to the next deadline.

    Sleepers wait in a heap; once the ready tasks have had a few loop rounds to run (so the
    others can register their own deadlines), the earliest sleeper is woken and time set to
    its deadline. Hooks registered with :meth:`call_at` run as time passes them, so a test
    scripts telemetry, mode changes and link drops at exact times; :meth:`advance` models
    code that took long (a stall).
    """

    _IDLE_ROUNDS = 30

    def __init__(self, start: float = 1000.0) -> None:
        self._now = start
        self._hooks: list[tuple[float, int, Callable[[], None]]] = []
        self._sleepers: list[tuple[float, int, asyncio.Future[None]]] = []
        self._order = itertools.count()
        self._advance_pending = False

    def monotonic(self) -> float:
        return self._now

    def call_at(self, when: float, hook: Callable[[], None]) -> None:
        heapq.heappush(self._hooks, (when, next(self._order), hook))

    def advance(self, seconds: float) -> None:
        self._run_hooks_until(self._now + seconds)

    def _run_hooks_until(self, target: float) -> None:
        while self._hooks and self._hooks[0][0] <= target:
            when, _, hook = heapq.heappop(self._hooks)
            self._now = max(self._now, when)
            hook()
        self._now = max(self._now, target)

    async def sleep_until(self, deadline: float) -> None:
        if deadline <= self._now:
            await asyncio.sleep(0)
            return
        loop = asyncio.get_running_loop()
        future: asyncio.Future[None] = loop.create_future()
        heapq.heappush(self._sleepers, (deadline, next(self._order), future))
        if not self._advance_pending:
            self._advance_pending = True
            loop.call_soon(self._advance_step, self._IDLE_ROUNDS)
        try:
            await future
        except asyncio.CancelledError:
            future.cancel()
            raise

    def _advance_step(self, rounds_left: int) -> None:
        loop = asyncio.get_running_loop()
        if rounds_left > 0:
            loop.call_soon(self._advance_step, rounds_left - 1)
            return
        self._advance_pending = False
        while self._sleepers:
            deadline, _, future = heapq.heappop(self._sleepers)
            if future.done():  # cancelled while waiting
                continue
            self._run_hooks_until(deadline)
            future.set_result(None)
            break
        if self._sleepers:
            self._advance_pending = True
            loop.call_soon(self._advance_step, self._IDLE_ROUNDS)
