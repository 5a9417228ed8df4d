"""One MCAP file per mission, written by a thread so the event loop never waits on a disk.

``write()`` only encodes the message (msgspec, microseconds) and queues it; the writer
thread adds it to the current chunk and closes the chunk (zstd) and flushes the file at
least every ``flush_interval_s``, so a power cut loses at most that much and a truncated
file still has every complete chunk (``onboard.record.reader`` reads those back).

A write error (disk full: ENOSPC) stops the recording, never the mission: the error is
kept (``error``), handed once to ``on_error`` (on the event loop when one is given), later
messages are dropped and counted, and what reached the disk stays readable.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib.metadata
import json
import logging
import platform
import queue
import re
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import msgspec
from mcap.writer import CompressionType, Writer

from onboard.record.channels import CHANNELS, MESSAGE_ENCODING, SCHEMA_ENCODING, channel_for

log = logging.getLogger(__name__)

PROFILE = ""  # no ROS profile: plain JSON channels
_MISSION_ID = re.compile(r"[A-Za-z0-9_\-]{1,64}")
_STOP = object()
VERSIONED_PACKAGES = {
    "onboard": "onboard",
    "mavsdk": "mavsdk",
    "casadi": "casadi",
    "clarabel": "clarabel",
    "zenoh": "eclipse-zenoh",
    "mcap": "mcap",
    "numpy": "numpy",
    "msgspec": "msgspec",
    "zstandard": "zstandard",
}


class RecordingError(RuntimeError):
    """The recording failed (cannot create the file, disk full...); the mission may go on."""


@dataclass(frozen=True)
class RecordingSummary:
    path: Path | None
    messages: int
    dropped: int
    chunks_flushed: int
    error: str | None


def package_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for name, distribution in VERSIONED_PACKAGES.items():
        try:
            versions[name] = importlib.metadata.version(distribution)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def _json(value: Any) -> str:
    if isinstance(value, msgspec.Struct):
        return msgspec.json.encode(value).decode()
    return json.dumps(value, default=str, sort_keys=True)


def mission_metadata(
    *,
    mission_id: str,
    vehicle_id: str | None = None,
    request: Any = None,
    config: Any = None,
    extra: Mapping[str, str] | None = None,
) -> dict[str, dict[str, str]]:
    """The file's metadata records: ``mission``, ``request`` and ``config`` (as JSON text),
    ``versions`` (onboard, mavsdk, casadi, clarabel, zenoh, mcap, numpy, ...)."""
    mission = {"mission_id": mission_id, "created_utc": _utc_stamp(time.time())}
    if vehicle_id is not None:
        mission["vehicle_id"] = vehicle_id
    mission.update(extra or {})
    records = {"mission": mission, "versions": package_versions()}
    if request is not None:
        records["request"] = {"json": _json(request)}
    if config is not None:
        records["config"] = {"json": _json(config)}
    return records


def _utc_stamp(unix_s: float) -> str:
    return time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(unix_s))


def recording_name(mission_id: str, unix_s: float) -> str:
    """``<UTC time>_<mission id>.mcap``: sorts by time, names the mission."""
    return f"{_utc_stamp(unix_s)}_{mission_id}.mcap"


class McapRecorder:
    """The recording of one mission (or of the daemon's idle time: ``mission_id="idle"``).

    The file is created, and the header, every channel's schema and the metadata written,
    in the constructor: a directory that cannot be written raises ``RecordingError`` before
    the mission starts. ``opener`` (tests) opens the path for binary writing.
    """

    def __init__(
        self,
        directory: str | Path,
        mission_id: str,
        metadata: Mapping[str, Mapping[str, str]] | None = None,
        flush_interval_s: float = 0.5,
        chunk_size: int = 262_144,
        *,
        on_error: Callable[[RecordingError], None] | None = None,
        loop: asyncio.AbstractEventLoop | None = None,
        max_queue: int = 100_000,
        clock_ns: Callable[[], int] = time.time_ns,
        opener: Callable[[Path], IO[bytes]] | None = None,
    ) -> None:
        if _MISSION_ID.fullmatch(mission_id) is None:
            raise ValueError(f"mission_id {mission_id!r}: 1-64 letters, digits, '_' or '-'")
        if not 0.0 < flush_interval_s <= 1.0:
            raise ValueError("flush_interval_s must be in (0, 1] s")
        self._flush_interval_s = flush_interval_s
        self._on_error = on_error
        self._loop = loop
        self._clock_ns = clock_ns
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=max_queue)
        self._error: RecordingError | None = None
        self._closed = False
        self._messages = 0
        self._dropped = 0
        self._chunks = 0
        self._lock = threading.Lock()
        self._path: Path | None = None
        try:
            self._path, self._file = self._create(Path(directory), mission_id, opener)
        except OSError as error:
            raise RecordingError(f"cannot create a recording in {directory}: {error}") from error
        try:
            self._writer = Writer(
                self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD
            )
            self._writer.start(profile=PROFILE, library=f"onboard {package_versions()['onboard']}")
            self._channel_ids: dict[str, int] = {}
            for spec in CHANNELS.values():
                schema_id = self._writer.register_schema(
                    spec.schema_name, SCHEMA_ENCODING, spec.schema_bytes
                )
                self._channel_ids[spec.topic] = self._writer.register_channel(
                    spec.topic, MESSAGE_ENCODING, schema_id
                )
            for name, data in (metadata or {}).items():
                self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
            self._file.flush()
        except OSError as error:
            with contextlib.suppress(OSError):
                self._file.close()
            raise RecordingError(f"cannot write {self._path}: {error}") from error
        self._thread = threading.Thread(target=self._run, name=f"mcap-{mission_id}", daemon=True)
        self._thread.start()

    @staticmethod
    def _create(
        directory: Path, mission_id: str, opener: Callable[[Path], IO[bytes]] | None
    ) -> tuple[Path, IO[bytes]]:
        directory.mkdir(parents=True, exist_ok=True)
        name = recording_name(mission_id, time.time())
        for attempt in range(100):
            path = directory / (name if attempt == 0 else name.replace(".mcap", f"-{attempt}.mcap"))
            if opener is not None:
                if not path.exists():
                    return path, opener(path)
                continue
            with contextlib.suppress(FileExistsError):
                return path, open(path, "xb")  # closed by the writer thread
        raise FileExistsError(f"{directory / name} and 99 variants exist")

    # ---- the caller's side (event loop) ---------------------------------------------

    @property
    def path(self) -> Path | None:
        return self._path

    @property
    def error(self) -> RecordingError | None:
        return self._error

    @property
    def dropped(self) -> int:
        return self._dropped

    def write(self, topic: str, message: msgspec.Struct, log_time_ns: int | None = None) -> bool:
        """Queue one message; never blocks. A wrong topic or type is a bug and raises."""
        channel_for(topic, message)
        if self._error is not None or self._closed:
            self._dropped += 1
            return False
        now = self._clock_ns()
        item = (
            self._channel_ids[topic],
            now if log_time_ns is None else log_time_ns,
            now,
            msgspec.json.encode(message),
        )
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self._dropped += 1
            if self._dropped == 1:
                log.warning("recording %s cannot keep up; dropping messages", self._path)
            return False
        return True

    def close(self) -> RecordingSummary:
        """Write the last chunk and the summary; blocks for the few ms that takes."""
        with self._lock:
            stopping = not self._closed
            self._closed = True
        while stopping and self._thread.is_alive():
            try:  # a full queue drains into the file; a dead thread needs no stop
                self._queue.put(_STOP, timeout=0.1)
                break
            except queue.Full:
                continue
        self._thread.join()
        return RecordingSummary(
            path=self._path,
            messages=self._messages,
            dropped=self._dropped,
            chunks_flushed=self._chunks,
            error=str(self._error) if self._error is not None else None,
        )

    async def aclose(self) -> RecordingSummary:
        return await asyncio.to_thread(self.close)

    # ---- the writer thread ------------------------------------------------------------

    def _run(self) -> None:
        writer, interval = self._writer, self._flush_interval_s
        next_flush = time.monotonic() + interval
        dirty = False
        try:
            while True:
                timeout = max(0.0, next_flush - time.monotonic())
                try:
                    item = self._queue.get(timeout=timeout)
                except queue.Empty:
                    item = None
                if item is _STOP:
                    break
                if item is not None:
                    channel_id, log_time, publish_time, data = item
                    writer.add_message(channel_id, log_time, data, publish_time)
                    self._messages += 1
                    dirty = True
                if time.monotonic() >= next_flush:
                    if dirty:
                        # closes the chunk (zstd) and flushes, no fsync
                        writer.flush()  # type: ignore[no-untyped-call]  # mcap's Writer is unannotated
                        self._chunks += 1
                        dirty = False
                    next_flush = time.monotonic() + interval
            writer.finish()  # type: ignore[no-untyped-call]  # mcap's Writer is unannotated
            self._file.close()
        except Exception as error:  # OSError (ENOSPC, EIO) or a bug: never die silently
            self._fail(error)

    def _fail(self, error: BaseException) -> None:
        failure = RecordingError(f"recording {self._path} failed: {error}")
        failure.__cause__ = error
        self._error = failure
        log.error("%s", failure)
        with contextlib.suppress(Exception):
            self._file.close()
        while True:  # what is still queued can no longer be written
            try:
                if self._queue.get_nowait() is not _STOP:
                    self._dropped += 1
            except queue.Empty:
                break
        if self._on_error is None:
            return
        if self._loop is not None:
            with contextlib.suppress(RuntimeError):  # loop closed: the error stays in .error
                self._loop.call_soon_threadsafe(self._on_error, failure)
        else:
            try:
                self._on_error(failure)
            except Exception:
                log.exception("recording on_error callback raised")
