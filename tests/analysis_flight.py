"""Fly one short real survey end to end and keep its MCAP file (for the analysis tests).

Everything is real except the ground link: the simulated PX4 over UDP, MAVSDK
(``MavsdkVehicle``), the daemon's state machine, the planner in its worker process, the
50 Hz streamer, the camera trigger and the MCAP recorder. The bus only collects what the
daemon publishes. A wind gust is injected mid-survey at a known wall-clock time, so the
tests can look for it in the tracking error.

Run it by hand to get a recording: ``.venv/bin/python tests/analysis_flight.py OUT_DIR``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from onboard.comms.messages import Event
from onboard.config import Config, load_config
from onboard.mission.daemon import Daemon
from onboard.mission.states import MissionState
from onboard.service.serve import build_daemon
from onboard.sim import SimParams, SimulatedAutopilot
from onboard.testing.bus import CollectingBus
from onboard.testing.ports import free_port as _free_udp_port
from onboard.vehicle.link import MavsdkVehicle

#: A 12 m x 12 m square at 5 m with the GoPro: two lanes of two viewpoints, v_blur 2.37 m/s,
#: flown at most 1.5 m/s per axis (slow enough that a gust stands out of the tracking lag)
#: and ending in a hold (a landing would add 15 s and nothing to analyse).
REQUEST: dict[str, Any] = {
    "name": "analysis test: 2 lanes x 3 viewpoints",
    "area_ned": [[4.0, -6.0], [16.0, -6.0], [16.0, 6.0], [4.0, 6.0]],
    "camera": "gopro-hero8-wide",
    "altitude_m": 5.0,
    "overlap_front": 0.3,
    "overlap_side": 0.3,
    "limits": {"v_max": 1.5},
    "end_action": "hold",
    "start": True,
}
TAKEOFF_ALTITUDE_M = 5.0
GUST_NED = (0.0, 5.0, 0.0)  # m/s, from the west: pushes the vehicle east (through SIH_KDV drag)
GUST_DURATION_S = 2.0


@dataclass(frozen=True)
class FlownSurvey:
    """What the flight knows about itself, for the tests to compare the analysis with."""

    path: Path
    viewpoints: int
    plan_duration_s: float
    gust_start_unix_s: float
    gust_end_unix_s: float
    gust_ned: tuple[float, float, float]
    sim_triggers: int
    events: list[Event]
    last_error: str | None


def _config(directory: Path, port: int) -> Config:
    toml = directory / "onboard.toml"
    toml.write_text(
        "\n".join(
            [
                'vehicle_id = "analysis"',
                "[vehicle]",
                f'connection_url = "udpin://127.0.0.1:{port}"',
                f"takeoff_altitude_m = {TAKEOFF_ALTITUDE_M}",
                "connect_timeout_s = 10.0",
                "health_timeout_s = 20.0",
                # This flight feeds the analysis tests, and a loaded test machine can starve
                # the simulator past the default 0.4 s telemetry watchdog; the watchdog
                # itself is tested in test_faults.
                "telemetry_timeout_s = 1.0",
                "[planner]",
                "time_limit_s = 30.0",
                # A 5 m survey: the minimum-time plan may dip a little between viewpoints.
                "[geofence]",
                "min_altitude_m = 2.0",
                "[record]",
                f"directory = {json.dumps(str(directory))}",
                "flush_interval_s = 0.2",
                "chunk_size = 32768",
                "",
            ]
        )
    )
    return load_config(toml)


async def _wait_state(daemon: Daemon, states: set[MissionState], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while daemon.state not in states:
        task = daemon._mission_task
        if task is not None and task.done():
            raise RuntimeError(
                f"the mission ended in {daemon.state.value} before "
                f"{sorted(s.value for s in states)}: {daemon.last_error}"
            )
        if time.monotonic() > deadline:
            raise TimeoutError(
                f"daemon still {daemon.state.value} after {timeout_s} s "
                f"(waiting for {sorted(s.value for s in states)}; "
                f"last error {daemon.last_error})"
            )
        await asyncio.sleep(0.02)


async def fly_survey(directory: Path, *, gust: bool = True, timeout_s: float = 90.0) -> FlownSurvey:
    """One survey from request to landing; returns the closed recording's path and facts."""
    directory.mkdir(parents=True, exist_ok=True)
    port = _free_udp_port()
    config = _config(directory, port)
    sim = SimulatedAutopilot(
        SimParams(), local_port=0, target=("127.0.0.1", port), boot_params={"TRIG_MODE": 1}
    )
    vehicle = MavsdkVehicle(
        config.vehicle.connection_url,
        connect_timeout_s=10.0,
        health_timeout_s=20.0,
        command_timeout_s=10.0,
        takeoff_timeout_s=30.0,
    )
    bus = CollectingBus()
    loop = asyncio.get_running_loop()
    daemon: Daemon | None = None
    connect = asyncio.ensure_future(vehicle.connect())
    sim.start()
    pump: asyncio.Future[None] | None = None
    try:
        await connect
        daemon = build_daemon(config, vehicle, bus, None, loop)
        pump = asyncio.ensure_future(daemon.pump_telemetry())
        await vehicle.wait_healthy()
        reply = await daemon.on_survey(json.dumps(REQUEST).encode())
        assert reply.accepted, reply.error
        await _wait_state(daemon, {MissionState.SURVEY, MissionState.REJECTED}, timeout_s)
        assert daemon.mission is not None and daemon.mission.plan_record is not None, (
            daemon.last_error
        )
        plan = daemon.mission.plan_record
        n_viewpoints = daemon.mission.task.grid.n_viewpoints
        # The trajectory starts after the offboard pre-roll; the gust hits 40 % into it.
        gust_in_s = config.vehicle.offboard_preroll_s + 0.4 * plan.duration_s
        now_unix = time.time()
        if gust:
            sim.set_wind(gust_ned=GUST_NED, gust_start_s=gust_in_s, gust_duration_s=GUST_DURATION_S)
        task = daemon._mission_task
        assert task is not None
        await asyncio.wait_for(asyncio.shield(task), timeout=timeout_s)
        path = daemon.last_recording
        assert path is not None, "the daemon made no recording"
        return FlownSurvey(
            path=Path(path),
            viewpoints=n_viewpoints,
            plan_duration_s=plan.duration_s,
            gust_start_unix_s=now_unix + gust_in_s if gust else math.nan,
            gust_end_unix_s=now_unix + gust_in_s + GUST_DURATION_S if gust else math.nan,
            gust_ned=GUST_NED if gust else (0.0, 0.0, 0.0),
            sim_triggers=len(sim.trigger_log),
            events=list(bus.events),
            last_error=daemon.last_error,
        )
    finally:
        if daemon is not None:
            await daemon.shutdown()
        if pump is not None:
            pump.cancel()
            with contextlib.suppress(BaseException):
                await pump
        connect.cancel()
        with contextlib.suppress(BaseException):
            await vehicle.close()
        sim.stop()


if __name__ == "__main__":
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/analysis-flight")
    started = time.monotonic()
    flown = asyncio.run(fly_survey(out))
    print(
        flown.path,
        f"{time.monotonic() - started:.1f} s",
        flown.last_error,
        f"sim triggers {flown.sim_triggers}/{flown.viewpoints}",
        f"gust at {flown.gust_start_unix_s:.2f}",
    )
