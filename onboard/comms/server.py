"""The daemon's side of Zenoh: queryables for survey and command, publishers, liveliness.

Zenoh runs query callbacks on its own threads; the mission logic lives on the asyncio loop.
Each query is therefore checked on the Zenoh thread (size, command shape, then the rate
budget of its class: cheap, and answered there so a flood never reaches the loop), then
handed to the loop with ``call_soon_threadsafe``. Every query is finished exactly once,
whatever happens: the handler's reply, an error reply when it raises or overruns its time,
or a shutdown reply on ``close()``. A caller is never left waiting for Zenoh's 10 s timeout.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import queue
import threading
import time
from collections.abc import Awaitable, Callable
from typing import Any, Literal

import msgspec
import zenoh

from onboard.comms.keys import Keys
from onboard.comms.messages import (
    Command,
    CommandReply,
    ErrorCode,
    Event,
    Status,
    SurveyReply,
    Telemetry,
)
from onboard.mission.request import MAX_COMMAND_BYTES, RequestError, decode_command

log = logging.getLogger(__name__)
_SHUTDOWN = "the daemon is shutting down"
_NOT_SERVING = "the daemon is not serving"

SurveyHandler = Callable[[bytes], Awaitable[SurveyReply]]
CommandHandler = Callable[[Command], Awaitable[CommandReply]]
_Kind = Literal["survey", "command"]


class TokenBucket:
    """Queries per second admitted: ``rate_hz`` on average, ``burst`` at once."""

    def __init__(self, rate_hz: float, burst: int, clock: Callable[[], float]) -> None:
        self._rate = rate_hz
        self._burst = float(burst)
        self._tokens = float(burst)
        self._clock = clock
        self._last = clock()

    def take(self) -> bool:
        now = self._clock()
        self._tokens = min(self._burst, self._tokens + (now - self._last) * self._rate)
        self._last = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False


QueryClass = Literal["safety", "survey", "control", "read"]

#: Commands that make the vehicle safe (abort: hold, then the end action). The daemon has
#: no separate hold or land command: abort is how a ground station commands both.
SAFETY_COMMANDS = frozenset({"abort"})
#: Commands that only read the daemon's state.
READ_COMMANDS = frozenset({"status", "plan"})


def query_class(kind: _Kind, command: str) -> QueryClass:
    """The budget a query draws on: survey requests, safety commands, reads, the rest."""
    if kind == "survey":
        return "survey"
    if command in SAFETY_COMMANDS:
        return "safety"
    if command in READ_COMMANDS:
        return "read"
    return "control"


class QueryLimiter:
    """One token bucket per query class, so a flood of one kind cannot starve another.

    A Zenoh 1.x ``Query`` does not say which session sent it (``source_info`` is whatever
    the querier chose to attach, usually nothing, and a flooder could forge it), so the
    split is by what is asked, not by who asks: a station flooding ``status`` empties the
    ``read`` budget only, and another station's ``abort``, ``start`` or survey request is
    admitted from its own. Safety commands have their own budget (``safety_rate_hz``,
    ``safety_burst``) and skip the in-flight cap; it exists only so that a flood of aborts
    cannot flood the event loop, and while it is spent at least ``safety_burst`` aborts
    were just handed to the daemon. Pure: the clock is given.
    """

    def __init__(
        self,
        rate_hz: float,
        burst: int,
        clock: Callable[[], float],
        *,
        safety_rate_hz: float | None = None,
        safety_burst: int | None = None,
    ) -> None:
        self._buckets: dict[QueryClass, TokenBucket] = {
            name: TokenBucket(rate_hz, burst, clock) for name in ("survey", "control", "read")
        }
        self._buckets["safety"] = TokenBucket(
            rate_hz if safety_rate_hz is None else safety_rate_hz,
            burst if safety_burst is None else safety_burst,
            clock,
        )

    def admit(self, query_class: QueryClass) -> bool:
        return self._buckets[query_class].take()


class _PendingQuery:
    """A query that must be finished exactly once, from whichever thread gets there first."""

    def __init__(self, query: zenoh.Query, key: str, kind: _Kind) -> None:
        self._query = query
        self._key = key
        self.kind: _Kind = kind
        self.command = ""  # known once the command payload is decoded
        self._lock = threading.Lock()
        self._done = False

    @property
    def done(self) -> bool:
        return self._done

    def finish(self, payload: bytes) -> bool:
        with self._lock:
            if self._done:
                return False
            self._done = True
            try:
                self._query.reply(self._key, payload, encoding=zenoh.Encoding.APPLICATION_JSON)
            except Exception:  # the querier may be gone (timed out, session closed)
                log.warning("could not reply on %s", self._key, exc_info=True)
            finally:
                with contextlib.suppress(Exception):
                    self._query.drop()  # type: ignore[no-untyped-call]  # zenoh's stub: unannotated
            return True


def _refusal(
    kind: _Kind, command: str, code: ErrorCode, message: str, field: str | None = None
) -> bytes:
    if kind == "survey":
        return msgspec.json.encode(SurveyReply.refused(code, message, field))
    return msgspec.json.encode(CommandReply.refused(command, code, message, field))


class _ReliableSender:
    """Status and events leave in order on their own thread, with congestion control BLOCK.

    With DROP, Zenoh discards a put that finds no free batch in its transmit queue within
    ``wait_before_drop`` (1 ms by default). Measured on a loaded two-core machine: a trigger
    event published after a burst of telemetry never reached the station. An event happens
    once (a picture, a failure, an abort) and a state change such as ABORTING may last less
    than a heartbeat, so both are put with BLOCK, which waits for the queue instead. BLOCK
    must not run on the mission loop: the loop only appends to a bounded queue here, and a
    link so slow that the queue fills loses the newest messages, counted and logged, never
    the loop's time. One thread keeps status and events in the order they happened.
    ``close`` sends what is queued first (for at most ``flush_s``).
    """

    def __init__(self, *, capacity: int = 1024) -> None:
        self._queue: queue.Queue[tuple[zenoh.Publisher, bytes] | None] = queue.Queue(
            maxsize=capacity
        )
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name="zenoh-reliable", daemon=True)
        self._thread.start()

    def send(self, publisher: zenoh.Publisher, payload: bytes) -> None:
        try:
            self._queue.put_nowait((publisher, payload))
        except queue.Full:
            self.dropped += 1
            if self.dropped == 1 or self.dropped % 100 == 0:
                log.warning("publish queue full: %d message(s) not published", self.dropped)

    def close(self, flush_s: float = 1.0) -> None:
        deadline = time.monotonic() + flush_s
        with contextlib.suppress(queue.Full):
            self._queue.put(None, timeout=flush_s)
        self._thread.join(timeout=max(0.0, deadline - time.monotonic()))

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            publisher, payload = item
            try:
                publisher.put(payload)
            except Exception:  # a dead link must not end the sender: later messages may pass
                log.warning("publish on %s failed", publisher.key_expr, exc_info=True)


class _Publishers:
    """Status, telemetry and events on one session, and the 1 Hz status heartbeat.

    No call blocks the caller and none raises: a dead link must not take the mission with
    it. Telemetry is a stream of states, the next replacing a lost one: it is put with
    congestion control DROP from the loop. Status and events go through ``_ReliableSender``.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        *,
        status_period_s: float,
        telemetry_rate_hz: float,
        clock: Callable[[], float],
        wall_clock: Callable[[], float],
    ) -> None:
        json = zenoh.Encoding.APPLICATION_JSON
        block, high = zenoh.CongestionControl.BLOCK, zenoh.Priority.DATA_HIGH
        self._status = session.declare_publisher(
            keys.status, encoding=json, congestion_control=block, priority=high
        )
        self._events = session.declare_publisher(
            keys.events, encoding=json, congestion_control=block, priority=high
        )
        self._telemetry = session.declare_publisher(
            keys.telemetry,
            encoding=json,
            congestion_control=zenoh.CongestionControl.DROP,
            express=True,
        )
        self._reliable = _ReliableSender()
        self._status_period_s = status_period_s
        self._telemetry_period_s = 1.0 / telemetry_rate_hz if telemetry_rate_hz > 0 else 0.0
        self._clock = clock
        self._wall_clock = wall_clock
        self._last_status: Status | None = None
        self._last_telemetry_at = -float("inf")
        self._heartbeat: asyncio.TimerHandle | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._closed = False

    def start_heartbeat(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        if self._status_period_s > 0:
            self._heartbeat = loop.call_later(self._status_period_s, self._beat)

    def status(self, status: Status) -> None:
        self._last_status = status
        self._send(self._status, status)

    def telemetry(self, telemetry: Telemetry) -> None:
        now = self._clock()
        if self._closed or now - self._last_telemetry_at < self._telemetry_period_s * 0.95:
            return
        self._last_telemetry_at = now
        try:
            self._telemetry.put(msgspec.json.encode(telemetry))
        except Exception:  # a dead link must not take the mission with it
            log.warning("publish on %s failed", self._telemetry.key_expr, exc_info=True)

    def event(self, event: Event) -> None:
        self._send(self._events, event)

    def close(self) -> None:
        self._closed = True
        if self._heartbeat is not None:
            self._heartbeat.cancel()
        self._reliable.close()
        for publisher in (self._status, self._events, self._telemetry):
            with contextlib.suppress(Exception):
                publisher.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stub: unannotated

    def _send(self, publisher: zenoh.Publisher, message: msgspec.Struct) -> None:
        if not self._closed:
            self._reliable.send(publisher, msgspec.json.encode(message))

    def _beat(self) -> None:
        """Republish the last status (time refreshed) so a quiet mission still shows 1 Hz."""
        if self._closed or self._loop is None:
            return
        if self._last_status is not None:
            self._send(
                self._status, msgspec.structs.replace(self._last_status, time=self._wall_clock())
            )
        self._heartbeat = self._loop.call_later(self._status_period_s, self._beat)


def _command_from(query: zenoh.Query, data: bytes) -> Command:
    """The JSON payload, or ``?command=status`` in the selector for quick CLI use."""
    if data.strip():
        return decode_command(data)
    parameters = query.parameters
    name = parameters.get("command") if parameters is not None else None
    if not name:
        raise RequestError("malformed", "command", "no payload and no ?command= parameter")
    body: dict[str, str] = {"command": name}
    mission_id = parameters.get("mission_id")
    if mission_id:
        body["mission_id"] = mission_id
    return decode_command(msgspec.json.encode(body))


class ZenohBus:
    """``Bus`` over a real Zenoh session.

    ``handler_timeout_s`` bounds each handler: past it the caller gets ``timeout`` and the
    handler is cancelled, so handlers must apply their state change after their last await.
    At most ``max_in_flight`` queries are handled at once and at most ``max_query_rate_hz``
    admitted per second (bursts of ``query_burst``) for each query class (``QueryLimiter``:
    survey, read, control, safety); the others are answered ``busy`` straight from the Zenoh
    thread without touching the event loop. A safety command (abort) is checked against its
    own budget only and never against the in-flight cap: it always gets through a flood.
    """

    def __init__(
        self,
        vehicle_id: str,
        config: zenoh.Config | None = None,
        *,
        session: zenoh.Session | None = None,
        max_request_bytes: int = 1_048_576,
        handler_timeout_s: float = 2.0,
        max_in_flight: int = 4,
        max_query_rate_hz: float = 20.0,
        query_burst: int = 10,
        status_period_s: float = 1.0,
        telemetry_rate_hz: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        if (config is None) == (session is None):
            raise ValueError("give exactly one of config (to open a session) or session")
        self.keys = Keys(vehicle_id)
        self._config = config
        self._session = session
        self._owns_session = session is None
        self._max_request_bytes = max_request_bytes
        self._handler_timeout_s = handler_timeout_s
        self._max_in_flight = max_in_flight
        # The publishers' settings, bound now; they are declared when the session opens.
        self._publishers_on = functools.partial(
            _Publishers,
            status_period_s=status_period_s,
            telemetry_rate_hz=telemetry_rate_hz,
            clock=clock,
            wall_clock=wall_clock,
        )
        self._limiter = QueryLimiter(max_query_rate_hz, query_burst, clock)
        self._lock = threading.Lock()
        self._pending: set[_PendingQuery] = set()
        self._tasks: set[asyncio.Task[None]] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._on_survey: SurveyHandler | None = None
        self._on_command: CommandHandler | None = None
        self._entities: list[Any] = []
        self._publishers: _Publishers | None = None
        self._token: zenoh.LivelinessToken | None = None
        self._closed = False
        self.stats = {"busy": 0, "too_large": 0, "timeout": 0, "internal": 0, "answered": 0}

    @classmethod
    def from_config(cls, config: Any, **options: Any) -> ZenohBus:
        """From an ``onboard.config.Config``: vehicle id, ``[zenoh]`` settings, size cap.

        With ``zenoh.access_control`` on, this reads and checks the secret files and raises
        ``ConfigError`` (naming the key) if one is missing, empty or readable by others.
        """
        from onboard.comms.zenoh_config import daemon_config

        return cls(
            config.vehicle_id,
            daemon_config(config.zenoh, vehicle_id=config.vehicle_id),
            max_request_bytes=config.zenoh.max_request_bytes,
            **options,
        )

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError("the bus is not started")
        return self._session

    # ---- lifecycle -------------------------------------------------------------------

    def start(
        self,
        loop: asyncio.AbstractEventLoop,
        on_survey: SurveyHandler,
        on_command: CommandHandler,
    ) -> None:
        """Open the session (if not given one) and declare everything; returns at once."""
        if self._loop is not None:
            raise RuntimeError("the bus is already started")
        self._loop = loop
        self._on_survey = on_survey
        self._on_command = on_command
        if self._session is None:
            assert self._config is not None
            self._session = zenoh.open(self._config)
        session = self._session
        self._publishers = self._publishers_on(session, self.keys)
        self._entities = [
            session.declare_queryable(
                self.keys.survey, lambda q: self._on_query("survey", q), complete=True
            ),
            session.declare_queryable(
                self.keys.command, lambda q: self._on_query("command", q), complete=True
            ),
        ]
        self._token = session.liveliness().declare_token(self.keys.alive)
        self._publishers.start_heartbeat(loop)

    def close(self) -> None:
        """Stop answering, finish every query still open, withdraw the liveliness token.

        Safe to call twice and from any thread; a query in a handler gets ``not_ready``.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            pending = list(self._pending)
        if self._publishers is not None:
            self._publishers.close()
        for entity in self._entities:
            with contextlib.suppress(Exception):
                entity.undeclare()
        for query in pending:
            query.finish(_refusal(query.kind, query.command, "not_ready", _SHUTDOWN))
        for task in list(self._tasks):
            task.cancel()
        if self._token is not None:
            with contextlib.suppress(Exception):
                self._token.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stub: unannotated
        if self._owns_session and self._session is not None:
            with contextlib.suppress(Exception):
                self._session.close()  # type: ignore[no-untyped-call]  # zenoh's stub: unannotated

    # ---- publishing (event loop thread; never blocks) --------------------------------

    def publish_status(self, status: Status) -> None:
        if self._publishers is not None and not self._closed:
            self._publishers.status(status)

    def publish_telemetry(self, telemetry: Telemetry) -> None:
        """Throttled to ``telemetry_rate_hz``: call it as often as telemetry arrives."""
        if self._publishers is not None and not self._closed:
            self._publishers.telemetry(telemetry)

    def publish_event(self, event: Event) -> None:
        if self._publishers is not None and not self._closed:
            self._publishers.event(event)

    # ---- queries ---------------------------------------------------------------------

    def _on_query(self, kind: _Kind, query: zenoh.Query) -> None:
        """Zenoh thread: admit or refuse, then hand over to the loop. Never raises."""
        key = self.keys.survey if kind == "survey" else self.keys.command
        pending = _PendingQuery(query, key, kind)
        try:
            self._admit(kind, query, pending)
        except Exception as error:  # a bug here must still answer the caller
            log.exception("query on %s failed before its handler", key)
            self.stats["internal"] += 1
            pending.finish(_refusal(kind, pending.command, "internal", f"internal error: {error}"))

    def _size_refusal(self, kind: _Kind, size: int) -> bytes | None:
        limit = self._max_request_bytes
        if kind == "command":
            limit = min(limit, MAX_COMMAND_BYTES)
        if size <= limit:
            return None
        return _refusal(kind, "", "too_large", f"payload is {size} bytes; at most {limit} accepted")

    def _admit(self, kind: _Kind, query: zenoh.Query, pending: _PendingQuery) -> None:
        """Size, then a command's shape (its name decides its budget), then the budgets.

        The size check comes first and a command payload is at most 64 KiB, so reading the
        command before the budgets costs microseconds even in a flood; a survey request
        (up to ``max_request_bytes``) is copied only once it is admitted.
        """
        if self._closed or self._loop is None:
            pending.finish(_refusal(kind, "", "not_ready", _NOT_SERVING))
            return
        payload = query.payload
        too_large = self._size_refusal(kind, len(payload) if payload is not None else 0)
        if too_large is not None:
            self.stats["too_large"] += 1
            pending.finish(too_large)
            return
        data = b""
        command: Command | None = None
        if kind == "command":
            data = payload.to_bytes() if payload is not None else b""
            try:
                command = _command_from(query, data)
            except RequestError as error:
                pending.finish(_refusal(kind, "", error.code, error.message, error.field))
                return
            pending.command = command.command
        budget = query_class(kind, pending.command)
        with self._lock:
            closed = self._closed
            busy = not closed and (
                (budget != "safety" and len(self._pending) >= self._max_in_flight)
                or not self._limiter.admit(budget)
            )
            if not closed and not busy:
                self._pending.add(pending)
        if closed:
            pending.finish(_refusal(kind, pending.command, "not_ready", _SHUTDOWN))
            return
        if busy:
            self.stats["busy"] += 1
            pending.finish(
                _refusal(kind, pending.command, "busy", "too many queries; try again shortly")
            )
            return
        try:
            if kind == "survey" and payload is not None:
                data = payload.to_bytes()
            self._loop.call_soon_threadsafe(self._dispatch, kind, pending, data, command)
        except Exception as error:
            with self._lock:
                self._pending.discard(pending)
            if not isinstance(error, RuntimeError):
                raise  # _on_query answers ``internal``
            # the loop is closed
            pending.finish(_refusal(kind, "", "not_ready", _NOT_SERVING))

    def _dispatch(
        self, kind: _Kind, pending: _PendingQuery, data: bytes, command: Command | None
    ) -> None:
        """Loop thread: run the handler as a task (tracked, so close() can cancel it)."""
        if self._closed:
            self._release(pending)
            pending.finish(_refusal(kind, pending.command, "not_ready", _SHUTDOWN))
            return
        task = asyncio.ensure_future(self._serve(kind, pending, data, command))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _serve(
        self, kind: _Kind, pending: _PendingQuery, data: bytes, command: Command | None
    ) -> None:
        name = command.command if command is not None else ""
        reply: bytes
        try:
            if kind == "survey":
                assert self._on_survey is not None
                result: msgspec.Struct = await asyncio.wait_for(
                    self._on_survey(data), self._handler_timeout_s
                )
                if not isinstance(result, SurveyReply):
                    raise TypeError(f"survey handler returned {type(result).__name__}")
            else:
                assert self._on_command is not None and command is not None
                result = await asyncio.wait_for(self._on_command(command), self._handler_timeout_s)
                if not isinstance(result, CommandReply):
                    raise TypeError(f"command handler returned {type(result).__name__}")
            reply = msgspec.json.encode(result)
            self.stats["answered"] += 1
        except asyncio.TimeoutError:
            self.stats["timeout"] += 1
            reply = _refusal(
                kind, name, "timeout", f"no answer within {self._handler_timeout_s:g} s"
            )
        except RequestError as error:
            reply = _refusal(kind, name, error.code, error.message, error.field)
        except asyncio.CancelledError:
            pending.finish(_refusal(kind, name, "not_ready", _SHUTDOWN))
            self._release(pending)
            raise
        except Exception as error:
            self.stats["internal"] += 1
            log.exception("%s handler raised", kind)
            reply = _refusal(
                kind, name, "internal", f"internal error: {type(error).__name__}: {error}"
            )
        pending.finish(reply)
        self._release(pending)

    def _release(self, pending: _PendingQuery) -> None:
        with self._lock:
            self._pending.discard(pending)
