"""The mission's one clock in flight: the vehicle link's monotonic clock, plus wall time.

Deadlines, ages and the survey's progress are measured on ``monotonic`` (the clock the
vehicle stamps its telemetry with, so they compare like with like); ``wall`` and ``wall_ns``
only stamp what a reader sees (status, events, log lines). Tests inject a virtual clock with
the same four methods.
"""

from __future__ import annotations

import asyncio
import time

from onboard.vehicle.clock import MonotonicClock


class SystemClock(MonotonicClock):
    async def sleep(self, seconds: float) -> None:
        """A coarse wait: a spin here would delay the stream's own precise wake-up."""
        await asyncio.sleep(seconds)

    def wall(self) -> float:
        return time.time()

    def wall_ns(self) -> int:
        return time.time_ns()
