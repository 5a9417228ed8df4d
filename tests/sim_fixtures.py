"""Helpers for tests that fly the simulated autopilot with the real MAVSDK client.

Import from test modules (``from tests.sim_fixtures import ...`` or ``from sim_fixtures``);
nothing here is a pytest fixture by itself so it stays out of the lead's conftest.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, System
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from onboard.sim import SimParams, SimulatedAutopilot


def free_udp_port() -> int:
    """A loopback UDP port free right now (bind 0, read it, release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class SimLink:
    """A running simulator and a MAVSDK client connected to it."""

    sim: SimulatedAutopilot
    mavsdk: Mavsdk
    system: System
    telemetry: TelemetryAsync
    action: ActionAsync
    offboard: OffboardAsync
    param: ParamAsync
    direct: MavlinkDirectAsync
    boot_mono: float  # time.monotonic() when the simulator booted (first heartbeat)

    def since_boot(self) -> float:
        return time.monotonic() - self.boot_mono


@contextlib.asynccontextmanager
async def sim_with_mavsdk(
    params: SimParams | None = None, boot_params: dict[str, float] | None = None
) -> AsyncIterator[SimLink]:
    """Boot a simulator sending to a fresh port where a real MAVSDK listens (udpin)."""
    port = free_udp_port()
    sim = SimulatedAutopilot(
        params or SimParams(), local_port=0, target=("127.0.0.1", port), boot_params=boot_params
    )
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        await mavsdk.add_any_connection(sim.mavsdk_url)
        sim.start()
        boot = time.monotonic()
        system = await mavsdk.first_autopilot(timeout_s=5.0)
        assert system is not None, "MAVSDK did not discover the simulated autopilot"
        yield SimLink(
            sim=sim,
            mavsdk=mavsdk,
            system=system,
            telemetry=TelemetryAsync(system),
            action=ActionAsync(system),
            offboard=OffboardAsync(system),
            param=ParamAsync(system),
            direct=MavlinkDirectAsync(system),
            boot_mono=boot,
        )
    finally:
        mavsdk.destroy()
        sim.stop()


async def wait_for(predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.02) -> float:
    """Poll until ``predicate()`` holds; returns the monotonic time it first did."""
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return time.monotonic()
        if time.monotonic() > deadline:
            raise TimeoutError(f"condition not met within {timeout_s} s")
        await asyncio.sleep(poll_s)


def within(value: float, reference: float, tolerance: float = 0.30) -> bool:
    """``value`` within ``tolerance`` (relative) of ``reference``."""
    return math.isfinite(value) and abs(value - reference) <= tolerance * abs(reference)


def mode_change_time(sim: SimulatedAutopilot, mode: str, after_s: float) -> float | None:
    """Sim-clock time of the first switch into ``mode`` after ``after_s``."""
    for t, name in list(sim.mode_log):
        if t > after_s and name == mode:
            return t
    return None
