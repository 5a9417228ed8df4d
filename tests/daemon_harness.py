"""Fly a survey end to end through the real daemon: simulator, MAVSDK, Zenoh, MCAP.

Shared by the daemon, analysis and fault tests, so one recipe makes every recording the
tests reason about. Nothing is faked except the ground station being in the same process.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from onboard.comms.server import ZenohBus
from onboard.config import Config, config_from_dict
from onboard.mission.daemon import Daemon
from onboard.mission.supervise import supervise
from onboard.service.serve import build_daemon
from onboard.sim import SimulatedAutopilot
from onboard.testing.ports import free_port
from onboard.vehicle.link import MavsdkVehicle

#: A small real survey: 30 m x 20 m at 8 m with the GoPro of the seed paper's flight.
SMALL_SURVEY: dict[str, Any] = {
    "name": "test survey",
    "area_ned": [[8.0, -10.0], [38.0, -10.0], [38.0, 10.0], [8.0, 10.0]],
    "camera": "gopro-hero8-wide",
    "altitude_m": 8.0,
    "overlap_front": 0.3,
    "overlap_side": 0.3,
    "shutter_s": 0.001,
    "max_blur_px": 0.5,
    "end_action": "land",
    "start": True,
}


def make_config(record_dir: Path, **sections: dict[str, Any]) -> tuple[Config, int]:
    """A config on fresh loopback ports; returns it and the Zenoh port."""
    mavlink_port = free_port()
    zenoh_port = free_port()
    data: dict[str, Any] = {
        "vehicle_id": "test1",
        "vehicle": {
            "connection_url": f"udpin://127.0.0.1:{mavlink_port}",
            "takeoff_altitude_m": 5.0,
        },
        "record": {"directory": str(record_dir)},
        "zenoh": {"listen": [f"tcp/127.0.0.1:{zenoh_port}"]},
    }
    for name, values in sections.items():
        data[name] = {**data.get(name, {}), **values}
    return config_from_dict(data), zenoh_port


def mavlink_port(config: Config) -> int:
    return int(config.vehicle.connection_url.rsplit(":", 1)[1])


@dataclass
class Flight:
    config: Config
    zenoh_endpoint: str
    sim: SimulatedAutopilot
    vehicle: MavsdkVehicle
    bus: ZenohBus
    daemon: Daemon

    async def wait_state(self, state: str, timeout_s: float) -> float:
        """Seconds until the daemon reaches ``state``; AssertionError on timeout."""
        start = time.monotonic()
        while self.daemon.state.value != state:
            if time.monotonic() - start > timeout_s:
                raise AssertionError(
                    f"daemon did not reach {state} in {timeout_s:g} s (now {self.daemon.state.value},"
                    f" last error {self.daemon.last_error})"
                )
            await asyncio.sleep(0.05)
        return time.monotonic() - start

    async def wait_mission_done(self, timeout_s: float) -> None:
        task = self.daemon._mission_task
        assert task is not None, "no mission was started"
        await asyncio.wait_for(asyncio.shield(task), timeout=timeout_s)


@contextlib.asynccontextmanager
async def running_daemon(
    record_dir: Path,
    *,
    boot_params: dict[str, float] | None = None,
    sim_setup: Callable[[SimulatedAutopilot], None] | None = None,
    **sections: dict[str, Any],
) -> AsyncIterator[Flight]:
    config, zenoh_port = make_config(record_dir, **sections)
    sim = SimulatedAutopilot(
        local_port=0,
        target=("127.0.0.1", mavlink_port(config)),
        boot_params={"TRIG_MODE": 1} if boot_params is None else boot_params,
    )
    if sim_setup is not None:
        sim_setup(sim)
    sim.start()
    vehicle = MavsdkVehicle(
        config.vehicle.connection_url,
        command_timeout_s=config.vehicle.command_timeout_s,
        takeoff_timeout_s=config.vehicle.takeoff_timeout_s,
    )
    loop = asyncio.get_running_loop()
    bus = ZenohBus.from_config(config)
    services: asyncio.Future[None] | None = None
    try:
        await vehicle.connect()
        daemon = build_daemon(config, vehicle, bus, None, loop)
        bus.start(loop, daemon.on_survey, daemon.on_command)
        services = asyncio.ensure_future(supervise(daemon.pump_telemetry()))
        yield Flight(config, f"tcp/127.0.0.1:{zenoh_port}", sim, vehicle, bus, daemon)
        await daemon.shutdown()
    finally:
        if services is not None:
            services.cancel()
            with contextlib.suppress(BaseException):
                await services
        bus.close()
        await vehicle.close()
        sim.stop()


def request_json(**changes: Any) -> str:
    return json.dumps({**SMALL_SURVEY, **changes})
