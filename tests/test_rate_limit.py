"""An abort always gets through: query budgets per class, pure and over real Zenoh."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import AsyncIterator

import pytest

from onboard.comms.client import ClientError, GroundClient
from onboard.comms.messages import Command, CommandReply, Status
from onboard.comms.server import QueryLimiter, ZenohBus, query_class
from onboard.comms.zenoh_config import make_config
from onboard.testing.ports import free_port

VEHICLE = "floodtest"


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def admitted(limiter: QueryLimiter, budget: str, n: int) -> int:
    return sum(limiter.admit(budget) for _ in range(n))  # type: ignore[arg-type]


def test_commands_are_classed_by_what_they_ask() -> None:
    assert query_class("command", "abort") == "safety"
    assert query_class("command", "status") == query_class("command", "plan") == "read"
    assert query_class("command", "start") == "control"
    assert query_class("survey", "") == "survey"


def test_a_flood_of_reads_leaves_every_other_budget_whole() -> None:
    clock = FakeClock()
    limiter = QueryLimiter(20.0, 10, clock)
    assert admitted(limiter, "read", 2000) == 10  # the burst, then nothing at the same instant
    assert admitted(limiter, "safety", 1) == 1
    assert admitted(limiter, "control", 1) == 1
    assert admitted(limiter, "survey", 1) == 1
    assert admitted(limiter, "read", 1) == 0


def test_budgets_refill_at_their_rate() -> None:
    clock = FakeClock()
    limiter = QueryLimiter(20.0, 10, clock, safety_rate_hz=50.0, safety_burst=5)
    assert admitted(limiter, "read", 100) == 10
    assert admitted(limiter, "safety", 100) == 5
    clock.now += 0.5
    assert admitted(limiter, "read", 100) == 10  # 0.5 s x 20/s, capped at the burst
    assert admitted(limiter, "safety", 100) == 5  # 25 earned, capped at its burst
    clock.now += 0.25
    assert admitted(limiter, "read", 100) == 5
    assert admitted(limiter, "safety", 100) == 5


def test_a_flood_of_aborts_is_bounded_too() -> None:
    """Safety has a budget of its own, not an unlimited one: aborts cannot flood the loop."""
    clock = FakeClock()
    limiter = QueryLimiter(20.0, 10, clock)
    assert admitted(limiter, "safety", 1000) == 10
    clock.now += 1.0
    assert admitted(limiter, "safety", 1000) == 10


# ---- through real Zenoh -----------------------------------------------------------------


class Daemon:
    def __init__(self) -> None:
        self.aborted = threading.Event()
        self.reads = 0

    async def on_survey(self, payload: bytes) -> object:
        raise AssertionError("no survey in this test")

    async def on_command(self, command: Command) -> CommandReply:
        status = Status(vehicle_id=VEHICLE, state="SURVEY", mission_id="m1", time=time.time())
        if command.command == "abort":
            self.aborted.set()
        else:
            self.reads += 1
        return CommandReply(ok=True, command=command.command, mission_id="m1", status=status)


@pytest.fixture
async def flooded() -> AsyncIterator[tuple[str, Daemon, ZenohBus]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = ZenohBus(VEHICLE, make_config(mode="peer", listen=[endpoint]), status_period_s=0.0)
    daemon = Daemon()
    bus.start(asyncio.get_running_loop(), daemon.on_survey, daemon.on_command)  # type: ignore[arg-type]
    yield endpoint, daemon, bus
    bus.close()


def flood(client: GroundClient, stop: threading.Event, until: float, codes: list[str]) -> None:
    """``status`` as fast as a thread can ask (bounded: 3,000 queries or ``until``)."""
    for _ in range(3000):
        if stop.is_set() or time.monotonic() > until:
            return
        try:
            reply = client.command("status", timeout_s=2.0)
        except ClientError:
            codes.append("no reply")
            continue
        codes.append(reply.error.code if reply.error else "ok")


async def test_an_abort_gets_through_a_status_flood(
    flooded: tuple[str, Daemon, ZenohBus],
) -> None:
    endpoint, daemon, bus = flooded
    stop = threading.Event()
    codes: list[str] = []
    with (
        GroundClient([endpoint], vehicle_id=VEHICLE) as flooder,
        GroundClient([endpoint], vehicle_id=VEHICLE) as operator,
    ):
        until = time.monotonic() + 6.0
        threads = [
            threading.Thread(target=flood, args=(flooder, stop, until, codes)) for _ in range(2)
        ]
        for thread in threads:
            thread.start()
        try:
            while codes.count("busy") < 200 and time.monotonic() < until:
                await asyncio.sleep(0.02)  # the flood is on: the read budget is spent
            assert codes.count("busy") >= 200, codes[-5:]
            reply = await operator.acommand("abort", "m1", timeout_s=2.0)
            # the flood goes on while the answer comes back: it was not a lull
            flooding_after = len(codes)
            await asyncio.sleep(0.1)
            assert len(codes) > flooding_after
        finally:
            stop.set()
            for thread in threads:
                await asyncio.to_thread(thread.join)
    assert reply.ok and reply.command == "abort", reply
    assert daemon.aborted.is_set()
    assert set(codes) <= {"ok", "busy"}
    assert bus.stats["busy"] == codes.count("busy")
    assert daemon.reads == codes.count("ok")
