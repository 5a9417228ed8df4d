"""The seams of the mission room: what it needs of the recording, the ground link and the
clock, each defined once here (the aircraft's is ``onboard.vehicle.protocol.Vehicle``).

The MCAP writer, the Zenoh bus and MAVSDK live behind them; the state machine is tested
against ``MemoryRecorder``, ``CollectingBus`` and ``FakeVehicle`` with the same code that
flies.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable, Coroutine, Mapping
from pathlib import Path
from typing import Any, Protocol

import msgspec

from onboard.comms.messages import Command, CommandReply, Event, Status, SurveyReply, Telemetry
from onboard.mission.planner import PlanningJob
from onboard.record.writer import RecordingError, RecordingSummary

SurveyHandler = Callable[[bytes], Awaitable[SurveyReply]]
CommandHandler = Callable[[Command], Awaitable[CommandReply]]


class Recorder(Protocol):
    """A mission recording (MCAP in flight, ``MemoryRecorder`` in tests)."""

    @property
    def path(self) -> Path | None: ...

    @property
    def error(self) -> RecordingError | None: ...

    def write(self, topic: str, message: msgspec.Struct, log_time_ns: int | None = None) -> bool:
        """Queue ``message`` on ``topic``; False if it was dropped (failed or overloaded)."""
        ...

    def close(self) -> RecordingSummary: ...


class LiveSink(Protocol):
    """Where recorded messages are also shown as they happen (``onboard.record.live``)."""

    def write(
        self, topic: str, message: msgspec.Struct, log_time_ns: int | None = None
    ) -> object: ...


class Bus(Protocol):
    """The ground link (Zenoh in flight, ``onboard.testing.bus.CollectingBus`` in tests)."""

    def start(
        self, loop: asyncio.AbstractEventLoop, on_survey: SurveyHandler, on_command: CommandHandler
    ) -> None: ...

    def publish_status(self, status: Status) -> None: ...

    def publish_telemetry(self, telemetry: Telemetry) -> None: ...

    def publish_event(self, event: Event) -> None: ...

    def close(self) -> None: ...


class Clock(Protocol):
    """The one clock of the mission: ``monotonic`` for deadlines and ages (the vehicle's
    telemetry times are on it too), ``wall``/``wall_ns`` only for stamps a reader sees."""

    def monotonic(self) -> float: ...

    async def sleep_until(self, deadline: float) -> None:
        """Wake at ``deadline`` precisely (the 50 Hz stream; may spin the last moment)."""
        ...

    async def sleep(self, seconds: float) -> None:
        """Wait about ``seconds``, never spinning (the watch, the watchdog)."""
        ...

    def wall(self) -> float: ...

    def wall_ns(self) -> int: ...


RecorderFactory = Callable[[str, Mapping[str, Mapping[str, str]]], Recorder]
#: The planner seam: a job and its time limit -> the PLAN.json dict (the worker in flight).
PlannerRunner = Callable[[PlanningJob, float], Coroutine[Any, Any, dict[str, Any]]]
