"""The Zenoh API over real Zenoh sessions on loopback (peer daemon, client ground station)."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator

import msgspec
import pytest
import zenoh
from waiting import wait_for

from onboard.comms.client import GroundClient, NoReply
from onboard.comms.messages import (
    Command,
    CommandReply,
    Event,
    Status,
    SurveyReply,
    Telemetry,
)
from onboard.comms.server import ZenohBus
from onboard.comms.zenoh_config import make_config
from onboard.config import Config
from onboard.mission.request import decode_request
from onboard.testing.ports import free_port

VEHICLE = "testdrone"
GOOD = {"area_ned": [[0, 0], [100, 0], [100, 80], [0, 80]], "altitude_m": 40.0}


class Daemon:
    """A stand-in for daemon.py: records what reached it; handlers are replaceable."""

    def __init__(self) -> None:
        self.surveys: list[bytes] = []
        self.commands: list[Command] = []
        self.survey_handler: Callable[[bytes], Awaitable[SurveyReply]] = self.accept
        self.command_handler: Callable[[Command], Awaitable[CommandReply]] = self.answer

    async def accept(self, payload: bytes) -> SurveyReply:
        request = decode_request(payload)  # RequestError -> the bus turns it into the reply
        assert request.area_ned is not None
        return SurveyReply.ok(f"m{len(self.surveys)}")

    async def answer(self, command: Command) -> CommandReply:
        status = Status(vehicle_id=VEHICLE, state="IDLE", time=time.time())
        return CommandReply(ok=True, command=command.command, status=status)

    async def on_survey(self, payload: bytes) -> SurveyReply:
        self.surveys.append(payload)
        return await self.survey_handler(payload)

    async def on_command(self, command: Command) -> CommandReply:
        self.commands.append(command)
        return await self.command_handler(command)


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
async def daemon() -> Daemon:
    return Daemon()


def make_bus(
    endpoint: str, *, zenoh_extra: dict[str, object] | None = None, **options: object
) -> ZenohBus:
    config = make_config(mode="peer", listen=[endpoint], extra=zenoh_extra)
    return ZenohBus(VEHICLE, config, **options)  # type: ignore[arg-type]


#: Telemetry is put with congestion control DROP, and Zenoh drops a put that finds no free
#: batch within ``wait_before_drop`` (1 ms by default): on a loaded machine its transmit
#: thread can be that late. A test that counts every sample the throttle lets through gives
#: the thread half a second, so what it measures is the throttle, not the machine's load.
PATIENT_DROP = {"transport/link/tx/queue/congestion_control/drop/wait_before_drop": 500_000}


@pytest.fixture
async def bus(endpoint: str, daemon: Daemon) -> AsyncIterator[ZenohBus]:
    bus = make_bus(endpoint, handler_timeout_s=0.5, status_period_s=0.2)
    bus.start(asyncio.get_running_loop(), daemon.on_survey, daemon.on_command)
    yield bus
    bus.close()


@pytest.fixture
def client(endpoint: str, bus: ZenohBus) -> Iterator[GroundClient]:
    with GroundClient([endpoint], vehicle_id=VEHICLE, timeout_s=3.0) as client:
        yield client


async def test_survey_is_answered_at_once(client: GroundClient, daemon: Daemon) -> None:
    reply = await client.asubmit(GOOD)
    assert reply == SurveyReply(accepted=True, mission_id="m1")
    assert msgspec.json.decode(daemon.surveys[0]) == GOOD
    # the wire form is exactly the documented one: no "error": null
    assert msgspec.json.encode(reply) == b'{"accepted":true,"mission_id":"m1"}'


async def test_bad_payload_gets_the_error_with_its_field(client: GroundClient) -> None:
    reply = await client.asubmit(b'{"area_ned": [[0, 0], [1, "x"], [2, 2]], "altitude_m": 40}')
    assert not reply.accepted and reply.error is not None
    assert (reply.error.code, reply.error.field) == ("malformed", "area_ned[1][1]")
    reply = await client.asubmit(b"not json at all")
    assert reply.error is not None and reply.error.code == "malformed"
    assert reply.error.field is None
    reply = await client.asubmit(b"\xff\xfe{}")
    assert reply.error is not None and "UTF-8" in reply.error.message


async def test_a_handler_that_raises_still_answers(client: GroundClient, daemon: Daemon) -> None:
    async def broken(_payload: bytes) -> SurveyReply:
        raise ZeroDivisionError("oops")

    daemon.survey_handler = broken
    reply = await client.asubmit(GOOD)
    assert reply.error is not None and reply.error.code == "internal"
    assert "ZeroDivisionError" in reply.error.message

    async def wrong_type(_payload: bytes) -> SurveyReply:
        return "yes"  # type: ignore[return-value]

    daemon.survey_handler = wrong_type
    reply = await client.asubmit(GOOD)
    assert reply.error is not None and reply.error.code == "internal"


async def test_a_slow_handler_is_cut_off_and_answered(client: GroundClient, daemon: Daemon) -> None:
    cancelled = asyncio.Event()

    async def hang(_payload: bytes) -> SurveyReply:
        try:
            await asyncio.sleep(30)
        except asyncio.CancelledError:
            cancelled.set()
            raise
        return SurveyReply.ok("never")

    daemon.survey_handler = hang
    started = time.monotonic()
    reply = await client.asubmit(GOOD)
    assert reply.error is not None and reply.error.code == "timeout"
    assert time.monotonic() - started < 3.0  # well before the client's own 3 s timeout
    assert cancelled.is_set()


async def test_oversized_payload_is_refused_before_the_handler(
    endpoint: str, daemon: Daemon
) -> None:
    bus = make_bus(endpoint, max_request_bytes=2048)
    bus.start(asyncio.get_running_loop(), daemon.on_survey, daemon.on_command)
    try:
        with GroundClient([endpoint], vehicle_id=VEHICLE) as client:
            big = msgspec.json.encode({**GOOD, "name": "x" * 4000})
            reply = await client.asubmit(big)
            assert reply.error is not None and reply.error.code == "too_large"
            assert "4" in reply.error.message and "2048" in reply.error.message
            assert daemon.surveys == []
    finally:
        bus.close()


async def test_commands(client: GroundClient, daemon: Daemon) -> None:
    reply = await client.acommand("status")
    assert reply.ok and reply.status is not None and reply.status.state == "IDLE"
    reply = await client.acommand("launch")
    assert not reply.ok and reply.error is not None
    assert (reply.error.code, reply.error.field) == ("unknown_command", "command")
    assert [c.command for c in daemon.commands] == ["status"]
    reply = await client.acommand("abort", mission_id="m7")
    assert reply.ok and daemon.commands[-1] == Command(command="abort", mission_id="m7")


async def test_command_from_selector_parameters(client: GroundClient, daemon: Daemon) -> None:
    """``z_get -s 'onboard/drone1/command?command=status'`` works without a payload."""

    def ask() -> bytes:
        replies = list(client.session.get(f"{client.keys.command}?command=plan", timeout=3.0))
        assert replies[0].ok is not None
        return replies[0].ok.payload.to_bytes()

    reply = msgspec.json.decode(await asyncio.to_thread(ask), type=CommandReply)
    assert reply.ok and reply.command == "plan" and daemon.commands[-1].command == "plan"


async def test_status_published_and_repeated(client: GroundClient, bus: ZenohBus) -> None:
    stream = client.statuses()
    first = asyncio.ensure_future(anext(stream))
    # No wait for the subscription to reach the daemon: the status repeats until it does.
    status = Status(vehicle_id=VEHICLE, state="PLANNING", mission_id="m1", time=time.time())
    bus.publish_status(status)
    got = await asyncio.wait_for(first, 3.0)
    assert (got.state, got.mission_id) == ("PLANNING", "m1")
    # nothing changes, yet the status keeps coming (heartbeat at status_period_s = 0.2 s)
    again = await asyncio.wait_for(anext(stream), 3.0)
    assert again.state == "PLANNING" and again.time >= got.time


async def test_telemetry_is_throttled_and_events_pass(endpoint: str, daemon: Daemon) -> None:
    now = [0.0]  # the bus's injected clock: the throttle sees exactly the times below
    bus = make_bus(endpoint, telemetry_rate_hz=5.0, clock=lambda: now[0], zenoh_extra=PATIENT_DROP)
    bus.start(asyncio.get_running_loop(), daemon.on_survey, daemon.on_command)
    client = GroundClient([endpoint], vehicle_id=VEHICLE, timeout_s=3.0)
    try:
        telemetry: list[Telemetry] = []
        events: list[Event] = []
        client.subscribe_telemetry(telemetry.append)
        client.subscribe_events(events.append)
        # Both subscriptions are live once a probe of each gets through (each probe a
        # second later on the bus clock, so the throttle lets it pass).
        probe = Event(time=0.0, kind="info", message="probe")

        def probed() -> bool:
            now[0] += 1.0
            bus.publish_telemetry(Telemetry(time=-1.0, position_ned=(-1.0, 0.0, 0.0)))
            bus.publish_event(probe)
            return bool(events) and bool(telemetry)

        await wait_for(probed, 10.0, "the telemetry and event subscriptions", poll_s=0.05)
        start = now[0] + 1.0
        for i in range(100):  # 100 samples 4 ms apart on the bus clock: 0.4 s
            now[0] = start + 0.004 * i
            bus.publish_telemetry(Telemetry(time=float(i), position_ned=(i, 0.0, -10.0)))
        bus.publish_event(Event(time=1.0, kind="trigger", message="viewpoint 3", data={"i": 3}))

        def measured() -> list[float]:
            return [t.position_ned[0] for t in telemetry if t.time >= 0.0]

        await wait_for(lambda: any(e.kind == "trigger" for e in events), 10.0, "the trigger event")
        # 5 Hz (a sample 0.19 s or more after the last): 0, 48 and 96, never the 100 offered.
        await wait_for(lambda: len(measured()) >= 3, 10.0, "three telemetry samples")
        assert measured() == [0.0, 48.0, 96.0]
        assert [e.data for e in events if e.message != "probe"] == [{"i": 3}]
    finally:
        client.close()
        bus.close()


async def test_no_event_lost_to_a_slow_station(endpoint: str, daemon: Daemon) -> None:
    """A station that stops reading for a while (a radio fade) loses no event.

    The burst (~10 MB) is more than loopback TCP and Zenoh's queues hold while the station's
    callback is stalled, so Zenoh's DROP would discard part of it; events are put with
    BLOCK from their own thread, so every one arrives, in order, and the mission loop was
    never held up publishing them.
    """
    bus = make_bus(endpoint)
    bus.start(asyncio.get_running_loop(), daemon.on_survey, daemon.on_command)
    client = GroundClient([endpoint], vehicle_id=VEHICLE, timeout_s=3.0)
    try:
        probes: list[Event] = []
        received: list[int] = []
        stalled = threading.Event()

        def on_event(event: Event) -> None:
            if event.message == "probe":
                probes.append(event)
                return
            if not stalled.is_set():
                stalled.set()
                time.sleep(1.5)  # the station stops reading: the link's buffers fill
            assert event.data is not None
            received.append(int(event.data["i"] or 0))

        client.subscribe_events(on_event)

        def probed() -> bool:
            bus.publish_event(Event(time=0.0, kind="info", message="probe"))
            return bool(probes)

        await wait_for(probed, 10.0, "the event subscription", poll_s=0.05)
        count, padding = 600, "x" * 16_000
        started = time.monotonic()
        for i in range(count):
            bus.publish_event(Event(time=float(i), kind="info", message=padding, data={"i": i}))
        publishing_s = time.monotonic() - started
        await wait_for(lambda: len(received) >= count, 20.0, f"all {count} events")
        assert received == list(range(count))
        assert publishing_s < 1.0, f"publishing blocked the loop for {publishing_s:.2f} s"
    finally:
        client.close()
        bus.close()


async def test_liveliness_token(endpoint: str, daemon: Daemon) -> None:
    bus = make_bus(endpoint)
    bus.start(asyncio.get_running_loop(), daemon.on_survey, daemon.on_command)
    with GroundClient([endpoint], vehicle_id=VEHICLE) as client:
        assert await asyncio.to_thread(client.vehicles, timeout_s=1.0) == [VEHICLE]
        bus.close()

        async def gone() -> bool:
            return await asyncio.to_thread(client.vehicles, timeout_s=0.3) == []

        await wait_for(gone, 5.0, "the liveliness token withdrawn")


async def test_busy_when_too_many_in_flight(endpoint: str, daemon: Daemon) -> None:
    release = asyncio.Event()

    async def wait(_payload: bytes) -> SurveyReply:
        await release.wait()
        return SurveyReply.ok("slow")

    daemon.survey_handler = wait
    bus = make_bus(endpoint, max_in_flight=1, handler_timeout_s=5.0)
    bus.start(asyncio.get_running_loop(), daemon.on_survey, daemon.on_command)
    try:
        with GroundClient([endpoint], vehicle_id=VEHICLE) as client:
            slow = asyncio.ensure_future(client.asubmit(GOOD))
            await wait_for(lambda: bool(daemon.surveys), 10.0, "the survey at its handler")
            second = await client.asubmit(GOOD)
            assert second.error is not None and second.error.code == "busy"
            release.set()
            assert (await slow).mission_id == "slow"
            assert bus.stats["busy"] == 1
    finally:
        bus.close()


async def test_query_flood_is_answered_busy(endpoint: str, daemon: Daemon) -> None:
    bus = make_bus(endpoint, max_query_rate_hz=10.0, query_burst=5)
    bus.start(asyncio.get_running_loop(), daemon.on_survey, daemon.on_command)
    try:
        with GroundClient([endpoint], vehicle_id=VEHICLE) as client:

            def flood() -> list[CommandReply]:
                return [client.command("status") for _ in range(40)]

            replies = await asyncio.to_thread(flood)
            codes = [r.error.code if r.error else "ok" for r in replies]
            assert set(codes) <= {"ok", "busy"}
            assert codes.count("busy") >= 20  # 40 at once, 5 burst + 10/s admitted
            assert len(daemon.commands) == codes.count("ok")
    finally:
        bus.close()


async def test_close_finishes_queries_in_flight(endpoint: str, daemon: Daemon) -> None:
    async def hang(_payload: bytes) -> SurveyReply:
        await asyncio.sleep(30)
        return SurveyReply.ok("never")

    daemon.survey_handler = hang
    bus = make_bus(endpoint, handler_timeout_s=20.0)
    bus.start(asyncio.get_running_loop(), daemon.on_survey, daemon.on_command)
    with GroundClient([endpoint], vehicle_id=VEHICLE, timeout_s=8.0) as client:
        pending = asyncio.ensure_future(client.asubmit(GOOD))
        await wait_for(lambda: bool(daemon.surveys), 10.0, "the survey at its handler")
        started = time.monotonic()
        bus.close()
        reply = await pending
        assert reply.error is not None and reply.error.code == "not_ready"
        assert time.monotonic() - started < 5.0


async def test_ground_station_vanishing_mid_query(endpoint: str, daemon: Daemon) -> None:
    release = asyncio.Event()

    async def wait(_payload: bytes) -> SurveyReply:
        await release.wait()
        return SurveyReply.ok("late")

    daemon.survey_handler = wait
    bus = make_bus(endpoint, handler_timeout_s=5.0)
    bus.start(asyncio.get_running_loop(), daemon.on_survey, daemon.on_command)
    try:
        gone = GroundClient([endpoint], vehicle_id=VEHICLE, timeout_s=1.0)
        lost = asyncio.ensure_future(gone.asubmit(GOOD))
        await wait_for(lambda: bool(daemon.surveys), 10.0, "the survey at its handler")
        gone.close()
        with pytest.raises(NoReply):
            await lost
        release.set()  # the late reply goes nowhere, quietly
        daemon.survey_handler = daemon.accept
        with GroundClient([endpoint], vehicle_id=VEHICLE) as client:
            assert (await client.asubmit(GOOD)).accepted
    finally:
        bus.close()


def test_a_dead_event_loop_is_answered_not_serving(endpoint: str) -> None:
    """The daemon's loop is gone but Zenoh still delivers queries: every query is answered
    ``not_ready`` from the Zenoh thread (never a 10 s timeout), and no handler runs."""
    daemon = Daemon()
    loop = asyncio.new_event_loop()
    bus = make_bus(endpoint, status_period_s=0.0)
    bus.start(loop, daemon.on_survey, daemon.on_command)
    loop.close()
    try:
        with GroundClient([endpoint], vehicle_id=VEHICLE, timeout_s=3.0) as client:
            survey = client.submit(GOOD)
            assert survey.error is not None and not survey.accepted
            assert (survey.error.code, survey.error.message) == (
                "not_ready",
                "the daemon is not serving",
            )
            command = client.command("status")
            assert command.error is not None and not command.ok
            assert (command.error.code, command.error.message) == (
                "not_ready",
                "the daemon is not serving",
            )
    finally:
        bus.close()
    assert daemon.surveys == [] and daemon.commands == []
    assert bus.stats["answered"] == 0 and bus.stats["internal"] == 0


async def test_no_daemon_means_no_reply(client: GroundClient, endpoint: str) -> None:
    with (
        GroundClient([endpoint], vehicle_id="nobody", timeout_s=0.5) as other,
        pytest.raises(NoReply, match="nobody"),
    ):
        await other.asubmit(GOOD)


def test_unreachable_endpoint_fails_fast() -> None:
    with pytest.raises(NoReply, match="cannot reach"):
        GroundClient([f"tcp/127.0.0.1:{free_port()}"], vehicle_id=VEHICLE)


def test_bus_from_daemon_config(endpoint: str) -> None:
    config = msgspec.convert(
        {"vehicle_id": "d7", "zenoh": {"listen": [endpoint], "max_request_bytes": 4096}}, Config
    )
    bus = ZenohBus.from_config(config)
    assert bus.keys.survey == "onboard/d7/survey"
    assert bus._max_request_bytes == 4096


def test_zenoh_config_has_scouting_off() -> None:
    config = make_config(listen=["tcp/127.0.0.1:0"], extra={"metadata": {"name": "x"}})
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(config.get_json("mode")) == "peer"
    with pytest.raises(ValueError, match="no/such/key"):
        make_config(extra={"no/such/key": 1})
    assert isinstance(config, zenoh.Config)
