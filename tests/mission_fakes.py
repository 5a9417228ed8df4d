"""Fakes for the mission's fast tests: a virtual clock with wall time, a planner that
needs no solver, and a daemon on ``FakeVehicle``, ``MemoryRecorder`` and ``CollectingBus``.

The planner flies rest to rest between viewpoints (two constant-thrust pieces per leg,
accelerate then brake), so the PLAN.json is exact and made in microseconds; everything
after the planner (preflight, arming, the 50 Hz stream, the triggers, the watch, the end
action) is the daemon's real code, in virtual time.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from analysis_flight import REQUEST as ANALYSIS_REQUEST

from onboard.cameras import load_camera_library
from onboard.config import config_from_dict
from onboard.constants import GRAVITY_NED
from onboard.mission.daemon import Daemon
from onboard.mission.planner import PlanningJob
from onboard.mission.states import MissionState
from onboard.testing.bus import CollectingBus
from onboard.testing.fake_vehicle import FakeVehicle
from onboard.testing.recorder import MemoryRecorder
from onboard.vehicle.clock import ManualClock

#: analysis_flight's 12 m x 12 m at 5 m with the GoPro: two lanes of two viewpoints, a few
#: seconds of survey, ending in HOLD.
TINY_SURVEY: dict[str, Any] = {**ANALYSIS_REQUEST, "name": "mission test"}
#: the states a survey passes through when nothing goes wrong, end action included
SURVEY_PATH = [
    "PLANNING",
    "READY",
    "PREFLIGHT",
    "ARMING",
    "TAKEOFF",
    "SURVEY",
    "FINISHING",
    "IDLE",
]
LEG_ACCELERATION = 4.0  # m/s^2 of the fake plan's accelerate-then-brake legs
UNIX_AT_START = 1_790_000_000.0


class VirtualClock(ManualClock):
    """``ManualClock`` (virtual monotonic time that jumps to the next deadline) with a wall
    clock that moves with it, as the mission's ``Clock`` port asks."""

    _IDLE_ROUNDS = 8  # few tasks run here: 8 loop rounds let each register its deadline

    async def sleep(self, seconds: float) -> None:
        await self.sleep_until(self.monotonic() + seconds)

    def wall(self) -> float:
        return UNIX_AT_START + self.monotonic()

    def wall_ns(self) -> int:
        return int(self.wall() * 1e9)


def ground_vehicle(clock: Any, cls: type[FakeVehicle] = FakeVehicle, **options: Any) -> FakeVehicle:
    """The scripted vehicle on the ground, camera triggering on, at the SITL home."""
    defaults: dict[str, Any] = {
        "position": (0.0, 0.0, 0.0),
        "armed": False,
        "in_air": False,
        "params": {"TRIG_MODE": 1},
        "telemetry_period_s": 0.05,
    }
    return cls(clock, **{**defaults, **options})


def request(**changes: Any) -> bytes:
    return json.dumps({**TINY_SURVEY, **changes}).encode()


def rest_to_rest_plan(job: PlanningJob) -> dict[str, Any]:
    """A PLAN.json through the job's viewpoints, stopping at each (exact, drag-free)."""
    gravity = np.array(GRAVITY_NED)
    points = [np.array(job.start_position_ned), *map(np.array, job.waypoints_ned)]
    pieces: list[dict[str, Any]] = []
    times: list[float] = []
    t = 0.0
    for a, b in itertools.pairwise(points):
        leg = b - a
        length = float(np.linalg.norm(leg))
        half = math.sqrt(length / LEG_ACCELERATION) if length > 0 else 0.05
        accel = leg / half**2
        pieces.append({"dt": half, "thrust_ned": (accel - gravity).tolist()})
        pieces.append({"dt": half, "thrust_ned": (-accel - gravity).tolist()})
        t += 2 * half
        times.append(t)
    return {
        "duration_s": t,
        "method": "rest-to-rest (test)",
        "status": "ok",
        "reason": "",
        "notes": [],
        "gravity_ned": list(GRAVITY_NED),
        "drag_per_s": 0.0,
        "start": {"position_ned": list(job.start_position_ned), "velocity_ned": [0.0] * 3},
        "pieces": pieces,
        "waypoint_piece_index": [2 * i + 1 for i in range(len(times))],
        "waypoint_times_s": times,
        "waypoints_ned": job.waypoints_ned,
        "timings_s": {"total": 0.0},
    }


async def instant_planner(job: PlanningJob, time_limit_s: float) -> dict[str, Any]:
    return rest_to_rest_plan(job)


Planner = Callable[[PlanningJob, float], Coroutine[Any, Any, dict[str, Any]]]


@dataclass
class Rig:
    daemon: Daemon
    vehicle: FakeVehicle
    bus: CollectingBus
    clock: VirtualClock
    recorders: list[MemoryRecorder] = field(default_factory=list)

    @property
    def states(self) -> list[str]:
        return [t.to_state for t in self.daemon.transitions]

    async def until(self, condition: Callable[[], bool], what: str, rounds: int = 200_000) -> None:
        """Let the loop (and virtual time) run until ``condition``; fails naming ``what``."""
        for _ in range(rounds):
            if condition():
                return
            await asyncio.sleep(0)
        raise AssertionError(f"never {what}; states {self.states}, error {self.daemon.last_error}")

    async def until_state(self, state: MissionState) -> None:
        await self.until(lambda: self.daemon.state is state, f"reached {state.value}")

    async def finished(self) -> None:
        task = self.daemon._mission_task
        assert task is not None
        await self.until(task.done, "ended the mission")
        task.result()


def rig(
    tmp_path: Path,
    *,
    planner: Planner = instant_planner,
    vehicle_fake: FakeVehicle | None = None,
    clock: VirtualClock | None = None,
    **sections: dict[str, Any],
) -> Rig:
    clock = clock if clock is not None else VirtualClock()
    config = config_from_dict(
        {
            # 10 Hz setpoints (the config's floor): the same code, a fifth of the wake-ups
            "vehicle": {
                "takeoff_altitude_m": 5.0,
                "setpoint_rate_hz": 10.0,
                **sections.pop("vehicle", {}),
            },
            "geofence": {"min_altitude_m": 2.0},
            "record": {"directory": str(tmp_path)},
            **sections,
        }
    )
    vehicle = vehicle_fake if vehicle_fake is not None else ground_vehicle(clock)
    bus = CollectingBus()
    recorders: list[MemoryRecorder] = []

    def recorder(mission_id: str, metadata: Any) -> MemoryRecorder:
        recorders.append(MemoryRecorder(clock_ns=clock.wall_ns))
        return recorders[-1]

    daemon = Daemon(
        config,
        vehicle=vehicle,
        bus=bus,
        recorder_factory=recorder,  # type: ignore[arg-type]
        cameras=load_camera_library(),
        planner=planner,
        clock=clock,
    )
    return Rig(daemon, vehicle, bus, clock, recorders)
