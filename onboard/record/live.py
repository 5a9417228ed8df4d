"""The live view: every recorded channel on a Foxglove WebSocket server, as it is written.

A ``Recorder``-like sink (``write(topic, message, log_time_ns)``, ``close()``) that the
daemon tees its recording into, so Foxglove on ``ws://drone:8765`` sees the topics, schema
names and JSON Schemas of ``onboard.record.channels`` byte for byte: a layout made on a
recording works live, and the other way round.

Why it cannot disturb the 50 Hz setpoints: foxglove-sdk's server runs on its own native
(tokio) threads; ``write`` on the event loop returns at once when no client subscribed to
the topic, and otherwise encodes (msgspec, microseconds) and hands the bytes to the SDK,
which queues them per client and drops the oldest for a slow one (``message_backlog_size``).
The SDK logs through Python's ``logging`` from its own threads while holding the GIL, so
its records go through a queue to a listener thread: a blocked stderr cannot stall it.

Why nothing reaches the daemon through it: the server advertises no capability (no client
publish, services, parameters, assets, connection graph). A client's ``advertise`` or
message is answered by the SDK with an error status and dropped; there is no callback into
this process at all.
"""

from __future__ import annotations

import logging
import logging.handlers
import queue
import threading
import time
from collections.abc import Callable

import msgspec

from onboard.record.channels import CHANNELS, MESSAGE_ENCODING, SCHEMA_ENCODING, channel_for

log = logging.getLogger(__name__)

_SDK_LOGGER = "foxglove"
_sdk_logs_routed = threading.Lock()
_sdk_listener: logging.handlers.QueueListener | None = None


class LiveViewError(RuntimeError):
    """The live view could not start (address in use, bad host); names the config key."""


class _ToRoot(logging.Handler):
    """Hands a record queued by the SDK's threads to the process's own handlers."""

    def emit(self, record: logging.LogRecord) -> None:
        root = logging.getLogger()
        if root.isEnabledFor(record.levelno):  # the daemon's --log-level applies
            root.handle(record)


def _route_sdk_logs() -> None:
    """Once per process: the SDK's log records go through a queue, INFO and above only."""
    global _sdk_listener
    with _sdk_logs_routed:
        if _sdk_listener is not None:
            return
        records: queue.SimpleQueue[logging.LogRecord] = queue.SimpleQueue()
        sdk = logging.getLogger(_SDK_LOGGER)
        sdk.setLevel(logging.INFO)
        sdk.propagate = False
        sdk.addHandler(logging.handlers.QueueHandler(records))
        _sdk_listener = logging.handlers.QueueListener(records, _ToRoot())
        _sdk_listener.start()


class LiveView:
    """A Foxglove WebSocket server on ``host:port`` publishing the recording's channels.

    ``port=0`` takes a free port (tests); ``port`` then tells which. Raises
    ``LiveViewError`` naming ``live.host``/``live.port`` when the server cannot start.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8765,
        *,
        name: str = "onboard",
        message_backlog_size: int = 1024,
        clock_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        _route_sdk_logs()
        import foxglove  # imported here: a daemon without the live view never loads it

        self._clock_ns = clock_ns
        self._context = foxglove.Context()
        self._channels = {
            spec.topic: foxglove.Channel(
                spec.topic,
                schema=foxglove.Schema(
                    name=spec.schema_name, encoding=SCHEMA_ENCODING, data=spec.schema_bytes
                ),
                message_encoding=MESSAGE_ENCODING,
                context=self._context,
                metadata={"description": spec.description},
            )
            for spec in CHANNELS.values()
        }
        try:
            self._server = foxglove.start_server(
                name=name,
                host=host,
                port=port,
                capabilities=[],
                supported_encodings=[],
                context=self._context,
                message_backlog_size=message_backlog_size,
            )
        except Exception as error:  # the SDK raises its own error types
            raise LiveViewError(
                f"live.host/live.port: cannot serve the live view on {host}:{port}: {error}"
            ) from None
        self.host = host
        self.port: int = int(self._server.port)
        self.sent = 0
        self.dropped = 0
        self._closed = False
        log.info("live view on ws://%s:%d (Foxglove)", host, self.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def write(self, topic: str, message: msgspec.Struct, log_time_ns: int | None = None) -> bool:
        """Publish one message to the clients subscribed to ``topic``; never blocks.

        False when nobody watches that topic (nothing is encoded) or the view is closed.
        A wrong topic or type is a bug and raises, as the recorder does.
        """
        channel_for(topic, message)
        channel = self._channels[topic]
        if self._closed or not channel.has_sinks():
            return False
        channel.log(
            msgspec.json.encode(message),
            log_time=self._clock_ns() if log_time_ns is None else log_time_ns,
        )
        self.sent += 1
        return True

    def close(self) -> None:
        """Stop the server (clients are disconnected); safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._server.stop()
        finally:
            for channel in self._channels.values():
                channel.close()
