"""``MemoryRecorder``: a mission recording kept in a list, for tests of the mission and of
anything else that records (no file, no writer thread, the same channel checks as MCAP).

It fits the mission's ``Recorder`` protocol by its shape, as ``McapRecorder`` does, so a
test that passes with it exercises the code that flies.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import msgspec

from onboard.record.channels import channel_for
from onboard.record.writer import RecordingError, RecordingSummary


class MemoryRecorder:
    """Keeps every message written, with its log time; refuses what MCAP would refuse."""

    def __init__(self, clock_ns: Callable[[], int] = time.time_ns) -> None:
        self.messages: list[tuple[str, msgspec.Struct, int]] = []
        self._clock_ns = clock_ns
        self._closed = False

    @property
    def path(self) -> Path | None:
        return None

    @property
    def error(self) -> RecordingError | None:
        return None

    def write(self, topic: str, message: msgspec.Struct, log_time_ns: int | None = None) -> bool:
        channel_for(topic, message)
        if self._closed:
            return False
        self.messages.append(
            (topic, message, self._clock_ns() if log_time_ns is None else log_time_ns)
        )
        return True

    def topic(self, topic: str) -> list[msgspec.Struct]:
        return [message for t, message, _ in self.messages if t == topic]

    def close(self) -> RecordingSummary:
        self._closed = True
        return RecordingSummary(None, len(self.messages), 0, 0, None)
