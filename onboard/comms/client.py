"""The ground station's side of Zenoh, for the CLI and the tests.

Queries block the calling thread (the CLI is a plain program); from asyncio use the ``a*``
variants, which run them in a worker thread so the loop keeps turning. Subscriptions call
back on Zenoh's threads, or feed an async iterator through ``call_soon_threadsafe``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re
from collections.abc import AsyncIterator, Callable, Mapping, Sequence
from typing import Any, TypeVar

import msgspec
import zenoh

from onboard.comms.keys import ALL_ALIVE, Keys, vehicle_from_key
from onboard.comms.messages import (
    Command,
    CommandName,
    CommandReply,
    Event,
    Status,
    SurveyReply,
    SurveyRequest,
    Telemetry,
)
from onboard.comms.zenoh_config import Credentials, Mode, ground_config

log = logging.getLogger(__name__)
M = TypeVar("M", bound=msgspec.Struct)


class ClientError(RuntimeError):
    """The drone could not be asked, or answered something that is not a reply."""


class NoReply(ClientError):
    """Nothing answered: the daemon is down, unreachable, or not this vehicle id."""


_SOURCE_PATH = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")
_SINGLE = re.compile(r"Single\(([^()]*)\)")


def zenoh_reason(error: BaseException) -> str:
    """Zenoh's error text without the Rust source location it appends (``at
    /root/.cargo/.../orchestrator.rs:447``), which tells a pilot nothing."""
    text = _SINGLE.sub(r"\1", _SOURCE_PATH.sub("", str(error))).strip()
    return text.rstrip(".!").strip() or type(error).__name__


def _unreachable(connect: Sequence[str], credentials: Credentials | None, reason: str) -> str:
    where = ", ".join(connect) or "any peer (no --connect given)"
    refused = (
        f"the drone refused user {credentials.user!r} (check the credentials file)"
        if credentials
        else "the drone requires credentials (pass --credentials FILE)"
    )
    return (
        f"cannot reach the drone at {where}: {reason}. Check that the onboard daemon runs "
        "there (systemctl status onboard), that the address and port match its "
        f"zenoh.listen, and the network in between; or {refused}"
    )


class GroundClient:
    """One ground-station session talking to the drone ``vehicle_id``.

    ``connect`` lists the endpoints of the drone (or a router), e.g. ``tcp/10.0.0.2:7447``.
    ``credentials`` (``Credentials.from_file(path)``) log in to a drone with access control
    on: without them, or with wrong ones, the drone refuses the session and this raises
    ``NoReply`` at once; a user who is not an operator gets ``NoReply`` from every query.
    """

    def __init__(
        self,
        connect: Sequence[str] = (),
        *,
        vehicle_id: str = "drone1",
        mode: Mode = "client",
        timeout_s: float = 5.0,
        session: zenoh.Session | None = None,
        extra: Mapping[str, Any] | None = None,
        credentials: Credentials | None = None,
    ) -> None:
        self.keys = Keys(vehicle_id)
        self.timeout_s = timeout_s
        self._owns_session = session is None
        if session is None:
            try:
                config = ground_config(connect, mode=mode, extra=extra, credentials=credentials)
                session = zenoh.open(config)
            except zenoh.ZError as error:
                raise NoReply(_unreachable(connect, credentials, zenoh_reason(error))) from None
        self._connect = tuple(connect)
        self._session = session
        self._subscribers: list[Any] = []

    def __enter__(self) -> GroundClient:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    @property
    def session(self) -> zenoh.Session:
        return self._session

    def close(self) -> None:
        for subscriber in self._subscribers:
            with contextlib.suppress(Exception):
                subscriber.undeclare()
        self._subscribers.clear()
        if self._owns_session:
            with contextlib.suppress(Exception):
                self._session.close()  # type: ignore[no-untyped-call]  # zenoh's stub: unannotated

    # ---- queries ---------------------------------------------------------------------

    def _query(self, key: str, payload: bytes, reply_type: type[M], timeout_s: float | None) -> M:
        timeout = self.timeout_s if timeout_s is None else timeout_s
        try:
            replies = self._session.get(key, payload=payload, timeout=timeout)
            for reply in replies:
                if reply.ok is not None:
                    data = reply.ok.payload.to_bytes()
                    try:
                        return msgspec.json.decode(data, type=reply_type)
                    except msgspec.DecodeError as error:
                        raise ClientError(f"{key} answered something else: {error}") from None
                if reply.err is not None:
                    message = reply.err.payload.to_string()
                    if "Timeout" in message or "timeout" in message:
                        break
                    raise ClientError(f"{key} answered an error: {zenoh_reason(message)}")
        except zenoh.ZError as error:
            raise ClientError(f"query on {key} failed: {zenoh_reason(error)}") from None
        via = f" via {', '.join(self._connect)}" if self._connect else ""
        raise NoReply(
            f"no answer on {key}{via} within {timeout:g} s. Check that the daemon is up, that "
            f"--vehicle {self.keys.vehicle_id} is its vehicle_id, and that this station is one "
            "of its operators"
        )

    def submit(
        self,
        request: bytes | str | SurveyRequest | Mapping[str, Any],
        *,
        timeout_s: float | None = None,
    ) -> SurveyReply:
        """Ask for a survey; the reply says accepted (with the mission id) or why not."""
        if isinstance(request, str):
            payload = request.encode()
        elif isinstance(request, bytes):
            payload = request
        else:
            payload = msgspec.json.encode(request)
        return self._query(self.keys.survey, payload, SurveyReply, timeout_s)

    def command(
        self,
        name: CommandName | str,
        mission_id: str | None = None,
        *,
        timeout_s: float | None = None,
    ) -> CommandReply:
        body: dict[str, str] = {"command": name}
        if mission_id is not None:
            body["mission_id"] = mission_id
        return self._query(self.keys.command, msgspec.json.encode(body), CommandReply, timeout_s)

    def status(self, *, timeout_s: float | None = None) -> Status | None:
        return self.command("status", timeout_s=timeout_s).status

    async def asubmit(
        self, request: bytes | str | SurveyRequest | Mapping[str, Any], **kw: Any
    ) -> SurveyReply:
        return await asyncio.to_thread(self.submit, request, **kw)

    async def acommand(self, name: str, mission_id: str | None = None, **kw: Any) -> CommandReply:
        return await asyncio.to_thread(self.command, name, mission_id, **kw)

    def vehicles(self, *, timeout_s: float = 2.0) -> list[str]:
        """Vehicle ids whose daemon is up (their liveliness token is present)."""
        found: set[str] = set()
        for reply in self._session.liveliness().get(ALL_ALIVE, timeout=timeout_s):
            if reply.ok is not None:
                vehicle = vehicle_from_key(str(reply.ok.key_expr))
                if vehicle is not None:
                    found.add(vehicle)
        return sorted(found)

    # ---- subscriptions ---------------------------------------------------------------

    def _subscribe(self, key: str, type_: type[M], callback: Callable[[M], None]) -> None:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                message = msgspec.json.decode(sample.payload.to_bytes(), type=type_)
            except msgspec.DecodeError:
                log.warning("ignoring a malformed message on %s", key)
                return
            try:
                callback(message)
            except Exception:
                log.exception("subscriber callback on %s raised", key)

        self._subscribers.append(self._session.declare_subscriber(key, on_sample))

    def subscribe_status(self, callback: Callable[[Status], None]) -> None:
        """``callback`` runs on a Zenoh thread for every status published."""
        self._subscribe(self.keys.status, Status, callback)

    def subscribe_telemetry(self, callback: Callable[[Telemetry], None]) -> None:
        self._subscribe(self.keys.telemetry, Telemetry, callback)

    def subscribe_events(self, callback: Callable[[Event], None]) -> None:
        self._subscribe(self.keys.events, Event, callback)

    async def _stream(
        self, subscribe: Callable[[Callable[[M], None]], None], maxsize: int
    ) -> AsyncIterator[M]:
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue[M] = asyncio.Queue(maxsize=maxsize)

        def put(message: M) -> None:
            if queue.full():  # a slow consumer sees the newest, not a backlog
                queue.get_nowait()
            queue.put_nowait(message)

        def on_message(message: M) -> None:
            with contextlib.suppress(RuntimeError):  # loop closed: nobody is listening
                loop.call_soon_threadsafe(put, message)

        subscribe(on_message)
        while True:
            yield await queue.get()

    def statuses(self, maxsize: int = 64) -> AsyncIterator[Status]:
        """``async for status in client.statuses(): ...`` (newest kept if you fall behind)."""
        return self._stream(self.subscribe_status, maxsize)

    def events(self, maxsize: int = 256) -> AsyncIterator[Event]:
        return self._stream(self.subscribe_events, maxsize)

    def telemetry(self, maxsize: int = 64) -> AsyncIterator[Telemetry]:
        return self._stream(self.subscribe_telemetry, maxsize)


__all__ = ["ClientError", "Command", "Credentials", "GroundClient", "NoReply"]
