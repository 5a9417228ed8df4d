"""Bad input never makes the daemon misbehave (issue 7): every malformed survey request or
command gets a specific refusal (code, field, a message saying what is wrong), changes
nothing, and the daemon keeps serving.

Everything goes the real way: a ground station's ``GroundClient`` queries a ``ZenohBus`` over
real Zenoh sessions on a free loopback port, into a real ``Daemon`` with the real camera
library, a scripted ``FakeVehicle`` standing disarmed on the ground and ``MemoryRecorder``
recordings. The Zenoh session pair is opened once for the module; each case gets a fresh
daemon and bus on it (declaring two queryables is cheaper than cleaning a daemon up), and
after its refusal a valid request must be accepted, planned and aborted through Zenoh.

The planner is the one seam replaced: the valid request is planned once, for real, by
``run_planning_job`` in this process, and the daemon's planner replays that PLAN.json (a
worker process per case would cost seconds each and test nothing about bad input).
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import json
import time
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import pytest
import zenoh
from daemon_harness import SMALL_SURVEY

from onboard.cameras import load_camera_library
from onboard.comms.client import GroundClient, NoReply
from onboard.comms.messages import CommandReply, SurveyReply
from onboard.comms.server import ZenohBus
from onboard.comms.zenoh_config import ground_config, make_config
from onboard.config import Config, config_from_dict
from onboard.mission.daemon import Daemon
from onboard.mission.planner import PlanningJob, WorkerError, run_planning_job
from onboard.mission.request import RequestError, admit_request
from onboard.mission.states import MissionState
from onboard.testing.fake_vehicle import FakeVehicle
from onboard.testing.ports import free_port
from onboard.testing.recorder import MemoryRecorder
from onboard.vehicle.clock import MonotonicClock

pytestmark = pytest.mark.timeout(120)

VEHICLE = "badinput"
HOME = (47.397742, 8.545594, 488.0)
CAMERAS = load_camera_library()

#: The request each case must still get accepted afterwards: the harness's small survey
#: (30 m x 20 m at 8 m, 8 viewpoints), waiting in READY instead of flying.
GOOD: dict[str, Any] = {**SMALL_SURVEY, "name": "still serving", "start": False}
#: A small WGS-84 area just north-east of HOME (the fake vehicle's home).
WGS84_AREA = [[47.3980, 8.5456], [47.3983, 8.5456], [47.3983, 8.5460], [47.3980, 8.5460]]
SENSOR_CAMERA = {
    "name": "one-inch",
    "image_width_px": 5472,
    "image_height_px": 3648,
    "sensor_width_mm": 13.2,
    "sensor_height_mm": 8.8,
    "focal_length_mm": 8.8,
}
FOV_CAMERA = {"image_width_px": 640, "image_height_px": 512, "hfov_deg": 50.0, "vfov_deg": 40.0}
STALE_MISSION = "20240101T000000Z-abcdef"


def make_daemon_config(record_dir: Path, **zenoh_settings: Any) -> Config:
    return config_from_dict(
        {
            "vehicle_id": VEHICLE,
            "record": {"directory": str(record_dir)},
            "zenoh": {"listen": [f"tcp/127.0.0.1:{free_port()}"], **zenoh_settings},
        }
    )


# ---- payloads -----------------------------------------------------------------------------


def req(**changes: Any) -> bytes:
    """GOOD with some keys changed (a value of ``...`` drops the key)."""
    body = {**GOOD, **changes}
    return json.dumps({k: v for k, v in body.items() if v is not ...}).encode()


def raw(text: str) -> bytes:
    """GOOD as JSON text with ``"altitude_m": 8.0`` replaced by ``text`` verbatim, for the
    literals json.dumps will not write (NaN from another encoder, 1e999, 400-digit ints)."""
    body = json.dumps(GOOD)
    assert '"altitude_m": 8.0' in body
    return body.replace('"altitude_m": 8.0', text).encode()


@functools.cache
def million_vertices() -> bytes:
    """A 10^6-vertex ring (8 MB of JSON): a point cloud, not a field boundary."""
    ring = ",".join(f"[{i % 997},{i % 991}]" for i in range(1_000_000))
    return f'{{"area_ned": [{ring}], "altitude_m": 20, "camera": "gopro-hero8-wide"}}'.encode()


def bow_tie(scale: float = 30.0) -> list[list[float]]:
    return [[0.0, 0.0], [scale, scale], [scale, 0.0], [0.0, scale]]


@dataclass(frozen=True)
class Bad:
    """One malformed input and the refusal it must get."""

    id: str
    payload: bytes
    code: str
    field: str | None
    says: str  # a fragment of the message (case-insensitive) that says what is wrong


SURVEY_CASES = [
    # -- not a request at all ---------------------------------------------------------------
    Bad("not-json", b"survey the north field please", "malformed", None, "not JSON"),
    Bad("not-utf8", b'{"name": "caf\xe9", "altitude_m": 8}', "malformed", None, "not UTF-8"),
    Bad("empty", b"", "malformed", None, "not JSON"),
    Bad("json-array", b"[[0, 0], [10, 0], [0, 10]]", "malformed", None, "expected `object`"),
    Bad("json-number", b"42", "malformed", None, "expected `object`"),
    Bad("json-null", b"null", "malformed", None, "expected `object`"),
    # -- wrong types ------------------------------------------------------------------------
    Bad("altitude-str", req(altitude_m="high"), "malformed", "altitude_m", "got `str`"),
    Bad("altitude-bool", req(altitude_m=True), "malformed", "altitude_m", "got `bool`"),
    Bad("area-str", req(area_ned="north field"), "malformed", "area_ned", "expected `array"),
    Bad(
        "vertex-str",
        req(area_ned=[[8, -10], [38, "x"], [38, 10]]),
        "malformed",
        "area_ned[1][1]",
        "got `str`",
    ),
    Bad(
        "vertex-3d",
        req(area_ned=[[8, -10, 0], [38, -10], [38, 10]]),
        "malformed",
        "area_ned[0]",
        "length 2",
    ),
    Bad("camera-number", req(camera=5), "malformed", "camera", "got `int`"),
    Bad("limits-list", req(limits=[11.0, 5.0]), "malformed", "limits", "expected `object"),
    Bad("start-str", req(start="yes"), "malformed", "start", "expected `bool`"),
    Bad(
        "image-px-float",
        req(camera={**FOV_CAMERA, "image_width_px": 640.5}),
        "malformed",
        "camera.image_width_px",
        "expected `int`",
    ),
    Bad("sweep-str", req(sweep_angle_deg="north"), "malformed", "sweep_angle_deg", "got `str`"),
    Bad(  # a lost decimal point: 4500 % 180 flew lanes at 0 deg instead of 45, silently
        "sweep-4500",
        req(sweep_angle_deg=4500),
        "invalid",
        "sweep_angle_deg",
        "must be in [-360, 360] deg",
    ),
    # -- unknown and missing fields -----------------------------------------------------------
    Bad("unknown-field", req(altitude=8.0), "malformed", "altitude", "unknown field"),
    Bad("unknown-limit", req(limits={"a_max": 3.0}), "malformed", "limits.a_max", "unknown field"),
    Bad(
        "unknown-camera-key",
        req(camera={**FOV_CAMERA, "iso": 100}),
        "malformed",
        "camera.iso",
        "unknown field",
    ),
    # msgspec kept the last of a repeated key: the survey flew at 100 m, not 8
    Bad(
        "altitude-twice",
        raw('"altitude_m": 8.0, "altitude_m": 100.0'),
        "malformed",
        "altitude_m",
        "given twice",
    ),
    Bad(
        "limit-twice",
        req(limits={"v_max": 5.0}).replace(b'"v_max": 5.0', b'"v_max": 5.0, "v_max": 9.0'),
        "malformed",
        "v_max",
        "given twice",
    ),
    Bad("missing-area", req(area_ned=...), "invalid", "area", "exactly one of area"),
    Bad("area-and-area-ned", req(area=WGS84_AREA), "invalid", "area", "exactly one of area"),
    Bad("no-gsd-no-altitude", req(altitude_m=...), "invalid", "gsd_m", "exactly one of gsd_m"),
    Bad("gsd-and-altitude", req(gsd_m=0.01), "invalid", "gsd_m", "exactly one of gsd_m"),
    Bad(
        "holes-ned-with-wgs84",
        req(area_ned=..., area=WGS84_AREA, holes_ned=[[[1, 1], [2, 1], [2, 2]]]),
        "invalid",
        "holes_ned",
        "goes with area_ned",
    ),
    # -- numbers that are not numbers ---------------------------------------------------------
    Bad("nan", raw('"altitude_m": NaN'), "malformed", None, "not JSON"),
    Bad("infinity", raw('"altitude_m": Infinity'), "malformed", None, "not JSON"),
    Bad("minus-infinity", raw('"altitude_m": -Infinity'), "malformed", None, "not JSON"),
    Bad("1e999", raw('"altitude_m": 1e999'), "invalid", "altitude_m", "out of range"),
    Bad(
        "vertex-minus-1e999",
        req(area_ned=[[8, -10], [-1e999, -10], [38, 10]]).replace(b"-Infinity", b"-1e999"),
        "invalid",
        "area_ned[1][0]",
        "out of range",
    ),
    Bad(
        "400-digit-int", raw('"altitude_m": 1' + "0" * 400), "invalid", "altitude_m", "out of range"
    ),
    # -- size ---------------------------------------------------------------------------------
    Bad("over-1-mib", req(name="x" * (1 << 20)), "too_large", None, "at most 1048576"),
    Bad("million-vertices", b"<million_vertices>", "too_large", None, "at most 1048576"),
    Bad(
        "20000-vertices",
        req(area_ned=[[i % 97, i % 89] for i in range(20_000)]),
        "too_large",
        "area_ned",
        "20000 vertices",
    ),
    # -- geometry -----------------------------------------------------------------------------
    Bad(
        "two-vertices",
        req(area_ned=[[8, -10], [38, 10]]),
        "invalid",
        "area_ned",
        "at least 3 vertices",
    ),
    Bad("bow-tie", req(area_ned=bow_tie()), "invalid", "area_ned", "self-intersection"),
    Bad(
        "collinear",
        req(area_ned=[[0, 0], [10, 10], [20, 20], [30, 30]]),
        "invalid",
        "area_ned",
        "zero area",
    ),
    Bad(
        "one-point-thrice",
        req(area_ned=[[5, 5], [5, 5], [5, 5]]),
        "invalid",
        "area_ned",
        "distinct vertices",
    ),
    Bad(
        "hole-outside",
        req(holes_ned=[[[100, 100], [110, 100], [110, 110]]]),
        "invalid",
        "holes_ned[0]",
        "must lie inside area_ned",
    ),
    Bad(
        "hole-bow-tie",
        req(holes_ned=[[[20, -2], [24, 2], [24, -2], [20, 2]]]),
        "invalid",
        "holes_ned[0]",
        "self-intersection",
    ),
    Bad(
        "vertex-1e300",
        req(area_ned=[[1e300, 0], [0, 1e300], [0, 0]]),
        "invalid",
        "area_ned",
        "from home",
    ),
    Bad(
        "area-too-large",
        req(
            area_ned=[[-1250, -1250], [1250, -1250], [1250, 1250], [-1250, 1250]], altitude_m=100.0
        ),
        "invalid",
        "area_ned",
        "survey.max_area_m2",
    ),
    Bad(
        "too-many-viewpoints",
        req(
            area_ned=[[-900, -900], [900, -900], [900, 900], [-900, 900]],
            altitude_m=5.0,
            overlap_front=0.95,
            overlap_side=0.95,
        ),
        "invalid",
        "area_ned",
        "viewpoints",
    ),
    # -- geofence -----------------------------------------------------------------------------
    Bad(
        "beyond-max-distance",
        req(area_ned=[[3000, 0], [3100, 0], [3100, 100], [3000, 100]]),
        "geofence",
        "area_ned",
        "geofence.max_distance_m",
    ),
    Bad(
        "wgs84-11-km-away",
        req(area_ned=..., area=[[47.50, 8.50], [47.501, 8.50], [47.501, 8.501]]),
        "geofence",
        "area",
        "geofence.max_distance_m",
    ),
    Bad(  # the same words, and why: a GeoJSON habit
        "wgs84-lat-lon-swapped",
        req(area_ned=..., area=[[lon, lat] for lat, lon in WGS84_AREA]),
        "geofence",
        "area",
        "latitude and longitude look swapped",
    ),
    Bad(
        "above-ceiling",
        req(altitude_m=150.0),
        "geofence",
        "altitude_m",
        "geofence.min_altitude_m/max_altitude_m",
    ),
    Bad("below-floor", req(altitude_m=2.0), "geofence", "altitude_m", "outside the geofence"),
    Bad(
        "gsd-needs-altitude-above-ceiling",
        req(altitude_m=..., gsd_m=0.5),
        "geofence",
        "gsd_m",
        "above the ceiling",
    ),
    # -- impossible cameras -------------------------------------------------------------------
    Bad(
        "zero-focal-length",
        req(camera={**SENSOR_CAMERA, "focal_length_mm": 0.0}),
        "invalid",
        "camera.focal_length_mm",
        "must be > 0",
    ),
    Bad(
        "negative-focal-length",
        req(camera={**SENSOR_CAMERA, "focal_length_mm": -8.8}),
        "invalid",
        "camera.focal_length_mm",
        "must be > 0",
    ),
    Bad(
        "zero-sensor-width",
        req(camera={**SENSOR_CAMERA, "sensor_width_mm": 0}),
        "invalid",
        "camera.sensor_width_mm",
        "must be > 0",
    ),
    Bad("zero-shutter", req(shutter_s=0.0), "invalid", "shutter_s", "must be > 0"),
    Bad(
        "zero-camera-shutter",
        req(camera={**SENSOR_CAMERA, "shutter_s": 0.0}, shutter_s=...),
        "invalid",
        "camera.shutter_s",
        "must be > 0",
    ),
    Bad("shutter-5-s", req(shutter_s=5.0), "invalid", "shutter_s", "must be <= 1 s"),
    # v_blur = blur x GSD / shutter was inf: accepted, then the planner refused it
    Bad("shutter-denormal", req(shutter_s=5e-324), "invalid", "shutter_s", "must be >= 1e-06 s"),
    Bad(
        "camera-shutter-1-ns",
        req(camera={**SENSOR_CAMERA, "shutter_s": 1e-9}, shutter_s=...),
        "invalid",
        "camera.shutter_s",
        "must be >= 1e-06 s",
    ),
    Bad(
        "hfov-180",
        req(camera={**FOV_CAMERA, "hfov_deg": 180.0}),
        "invalid",
        "camera.hfov_deg",
        "(0, 180)",
    ),
    Bad(
        "zero-image-width",
        req(camera={**FOV_CAMERA, "image_width_px": 0}),
        "invalid",
        "camera.image_width_px",
        "must be > 0",
    ),
    Bad(
        "camera-without-optics",
        req(camera={"image_width_px": 640, "image_height_px": 512}),
        "invalid",
        "camera",
        "hfov_deg and vfov_deg",
    ),
    Bad(
        "unknown-camera",
        req(camera="nikon-d850"),
        "invalid",
        "camera",
        "unknown camera 'nikon-d850'",
    ),
    Bad("blank-camera", req(camera="  "), "invalid", "camera", "must name a camera"),
    # -- survey settings ------------------------------------------------------------------------
    Bad("overlap-1", req(overlap_front=1.0), "invalid", "overlap_front", "[0, 0.95]"),
    Bad("overlap-1.5", req(overlap_side=1.5), "invalid", "overlap_side", "[0, 0.95]"),
    Bad("overlap-negative", req(overlap_front=-0.1), "invalid", "overlap_front", "[0, 0.95]"),
    Bad("blur-zero", req(max_blur_px=0.0), "invalid", "max_blur_px", "must be > 0"),
    Bad("blur-negative", req(max_blur_px=-1.0), "invalid", "max_blur_px", "must be > 0"),
    Bad(
        "bad-end-action",
        req(end_action="crash"),
        "malformed",
        "end_action",
        "invalid enum value 'crash'",
    ),
    Bad("name-too-long", req(name="n" * 201), "invalid", "name", "at most 200 characters"),
    # -- limits ---------------------------------------------------------------------------------
    Bad(
        "u-max-below-hover",
        req(limits={"u_max": 9.0}),
        "invalid",
        "limits.u_max",
        "could not hover",
    ),
    Bad("u-max-zero", req(limits={"u_max": 0.0}), "invalid", "limits.u_max", "must be > 0"),
    Bad("v-max-zero", req(limits={"v_max": 0.0}), "invalid", "limits.v_max", "must be > 0"),
    Bad("v-max-negative", req(limits={"v_max": -3.0}), "invalid", "limits.v_max", "must be > 0"),
    Bad(  # accepted, then refused by the planner (before its bound: planned for centuries)
        "v-max-nanometre-per-second",
        req(limits={"v_max": 1e-9}),
        "invalid",
        "limits.v_max",
        "must be >= 0.001 m/s",
    ),
    Bad(
        "u-max-above-config",
        req(limits={"u_max": 30.0}),
        "invalid",
        "limits.u_max",
        "above the configured 16",
    ),
    Bad(
        "v-max-above-config",
        req(limits={"v_max": 25.0}),
        "invalid",
        "limits.v_max",
        "above the configured 10",
    ),
    # -- WGS-84 ---------------------------------------------------------------------------------
    Bad(
        "latitude-95",
        req(area_ned=..., area=[[47.398, 8.5456], [95.0, 8.5456], [47.3983, 8.546]]),
        "invalid",
        "area[1][0]",
        "latitude must be in [-90, 90]",
    ),
    Bad(
        "longitude-200",
        req(area_ned=..., area=[[47.398, 8.5456], [47.3983, 8.5456], [47.3983, 200.0]]),
        "invalid",
        "area[2][1]",
        "longitude must be in [-180, 180]",
    ),
    Bad(
        "home-latitude-91",
        req(area_ned=..., area=WGS84_AREA, home=[91.0, 8.5, 400.0]),
        "invalid",
        "home[0]",
        "latitude must be in [-90, 90]",
    ),
]

COMMAND_CASES = [
    Bad(
        "unknown-command",
        b'{"command": "self_destruct"}',
        "unknown_command",
        "command",
        "unknown command 'self_destruct'",
    ),
    Bad("not-json", b"start", "malformed", None, "not JSON"),
    Bad("not-utf8", b'{"command": "st\xe4rt"}', "malformed", None, "not UTF-8"),
    Bad("json-array", b'["start"]', "malformed", None, "expected `object`"),
    Bad("command-number", b'{"command": 1}', "malformed", "command", "expected `str`"),
    Bad(
        "mission-id-number",
        b'{"command": "abort", "mission_id": 7}',
        "malformed",
        "mission_id",
        "got `int`",
    ),
    Bad(
        "unknown-field",
        b'{"command": "status", "force": true}',
        "malformed",
        "force",
        "unknown field",
    ),
    Bad(
        "missing-command", b'{"mission_id": "x"}', "malformed", "command", "required field missing"
    ),
    Bad("empty", b"", "malformed", "command", "no payload"),
    Bad(  # the last of a repeated key won: a status query aborted the mission
        "command-twice",
        b'{"command": "status", "command": "abort"}',
        "malformed",
        "command",
        "given twice",
    ),
    Bad(
        "mission-id-too-long",
        json.dumps({"command": "abort", "mission_id": "m" * 500}).encode(),
        "invalid",
        "mission_id",
        "at most 128 characters",
    ),
    Bad(
        "over-64-kib",
        json.dumps({"command": "status", "mission_id": "m" * 70_000}).encode(),
        "too_large",
        None,
        "at most 65536",
    ),
    Bad(
        "start-nothing-planned",
        b'{"command": "start"}',
        "not_ready",
        None,
        "nothing to start in state IDLE",
    ),
    Bad("abort-nothing", b'{"command": "abort"}', "not_ready", None, "no mission to abort"),
    Bad(
        "stale-mission-id",
        json.dumps({"command": "abort", "mission_id": STALE_MISSION}).encode(),
        "not_ready",
        "mission_id",
        "not the current mission",
    ),
    Bad(
        "plan-stale-mission-id",
        json.dumps({"command": "plan", "mission_id": STALE_MISSION}).encode(),
        "not_ready",
        "mission_id",
        "not the current mission",
    ),
    # an empty id read "mission  is not the current mission"
    Bad(
        "empty-mission-id",
        b'{"command": "abort", "mission_id": ""}',
        "not_ready",
        "mission_id",
        "mission '' is not the current mission",
    ),
]


# ---- the rig ------------------------------------------------------------------------------


@dataclass
class Rig:
    """One daemon on the module's Zenoh sessions, and what it must leave untouched."""

    config: Config
    daemon: Daemon
    vehicle: FakeVehicle
    bus: ZenohBus
    client: GroundClient
    recorders: list[MemoryRecorder] = field(default_factory=list)
    plans: dict[str, Any] = field(default_factory=dict)

    async def submit(self, payload: bytes) -> SurveyReply:
        return await self.client.asubmit(payload)

    async def command_raw(self, payload: bytes) -> CommandReply:
        return await asyncio.to_thread(_query_raw, self.client, payload)

    async def command(self, name: str, mission_id: str | None = None) -> CommandReply:
        return await self.client.acommand(name, mission_id)

    def assert_unchanged(self) -> None:
        """No mission, no state change, no recording, nothing sent to the vehicle."""
        daemon, vehicle = self.daemon, self.vehicle
        assert daemon.state is MissionState.IDLE
        assert daemon.mission is None and daemon._mission_task is None
        assert daemon.transitions == []
        assert daemon.last_error is None
        assert self.recorders == []
        assert not vehicle.armed and not vehicle.in_air
        assert vehicle.commands == [] and vehicle.setpoints == [] and vehicle.offboard_starts == []

    async def wait_state(self, state: MissionState, timeout_s: float = 5.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.daemon.state is not state:
            assert time.monotonic() < deadline, f"still {self.daemon.state}, not {state}"
            await asyncio.sleep(0.01)

    async def assert_still_serving(self) -> None:
        """A valid request is accepted, planned, and aborted through Zenoh; IDLE again."""
        reply = await self.submit(req())
        assert reply.accepted and reply.error is None and reply.mission_id, reply
        mission = self.daemon.mission
        assert mission is not None and mission.mission_id == reply.mission_id
        assert len(self.recorders) == 1
        # the module's first GOOD is planned for real (then replayed): on a loaded machine
        # that solve alone can take seconds, and planning speed is not what this checks
        await self.wait_state(MissionState.READY, timeout_s=60.0)
        status = await self.command("status")
        assert status.ok and status.status is not None
        assert (status.status.state, status.status.mission_id) == ("READY", reply.mission_id)
        aborted = await self.command("abort", reply.mission_id)
        assert aborted.ok, aborted
        task = self.daemon._mission_task
        assert task is not None
        await asyncio.wait_for(asyncio.shield(task), timeout=5.0)
        assert self.daemon.state is MissionState.IDLE
        assert [t.to_state for t in self.daemon.transitions] == ["PLANNING", "READY", "IDLE"]
        recorded = self.recorders[0].topic("/survey/request")
        assert len(recorded) == 1 and recorded[0].name == GOOD["name"]  # type: ignore[attr-defined]
        assert not self.vehicle.armed and self.vehicle.commands == []


def _query_raw(client: GroundClient, payload: bytes) -> CommandReply:
    """A command query with exactly these bytes (GroundClient.command always sends JSON)."""
    for reply in client.session.get(client.keys.command, payload=payload, timeout=5.0):
        if reply.ok is not None:
            return msgspec.json.decode(reply.ok.payload.to_bytes(), type=CommandReply)
        raise AssertionError(f"error reply: {reply.err.payload.to_string()}")  # type: ignore[union-attr]
    raise NoReply("no answer on the command key")


@pytest.fixture(scope="module")
def sessions() -> Iterator[tuple[zenoh.Session, GroundClient]]:
    """One drone session (peer, listening on a free port) and one ground client for all."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    drone = zenoh.open(make_config(mode="peer", listen=[endpoint]))
    ground = zenoh.open(ground_config([endpoint]))
    client = GroundClient(vehicle_id=VEHICLE, timeout_s=5.0, session=ground)
    try:
        yield drone, client
    finally:
        ground.close()
        drone.close()


@pytest.fixture(scope="module")
def plan_cache() -> dict[str, Any]:
    """PLAN.json by planning job: GOOD is planned once for real, then replayed."""
    return {}


async def start_rig(
    drone: zenoh.Session, client: GroundClient, config: Config, plans: dict[str, Any]
) -> Rig:
    vehicle = FakeVehicle(MonotonicClock(), position=(0.0, 0.0, 0.0), armed=False, in_air=False)
    vehicle.home_lla = HOME  # as MavsdkVehicle reports it
    recorders: list[MemoryRecorder] = []

    def recorder_factory(mission_id: str, metadata: Any) -> MemoryRecorder:
        recorders.append(MemoryRecorder())
        return recorders[-1]

    async def replay_planner(job: PlanningJob, time_limit_s: float) -> dict[str, Any]:
        key = json.dumps(dataclasses.asdict(job), sort_keys=True)
        if key not in plans:
            if plans:  # only GOOD is ever accepted here: any other job is a test bug
                raise WorkerError("raised", f"unexpected planning job {key}")
            # off the event loop, as the daemon's planner worker is: a solve that blocked the
            # loop held the survey reply past the client's timeout on a loaded machine
            plans[key] = await asyncio.to_thread(run_planning_job, job)
        return plans[key]

    bus = ZenohBus(
        VEHICLE,
        session=drone,
        max_request_bytes=config.zenoh.max_request_bytes,
        status_period_s=0.0,
        max_query_rate_hz=1000.0,  # the rate limit has its own tests (test_comms.py)
        query_burst=1000,
    )
    daemon = Daemon(
        config,
        vehicle=vehicle,  # type: ignore[arg-type]
        bus=bus,
        recorder_factory=recorder_factory,  # type: ignore[arg-type]
        cameras=CAMERAS,
        planner=replay_planner,
    )
    bus.start(asyncio.get_running_loop(), daemon.on_survey, daemon.on_command)
    rig = Rig(config, daemon, vehicle, bus, client, recorders, plans)
    # The queryables are declared asynchronously: ask until the daemon answers.
    deadline = time.monotonic() + 5.0
    while True:
        try:
            if (await client.acommand("status", timeout_s=1.0)).ok:
                break
        except NoReply:
            assert time.monotonic() < deadline, "the daemon's queryables never appeared"
            await asyncio.sleep(0.02)
    return rig


async def stop_rig(rig: Rig) -> None:
    task = rig.daemon._mission_task
    if task is not None and not task.done():
        rig.daemon.abort("test ended")
        await asyncio.wait_for(asyncio.shield(task), timeout=5.0)
    rig.bus.close()


@pytest.fixture
async def rig(
    sessions: tuple[zenoh.Session, GroundClient], plan_cache: dict[str, Any], tmp_path: Path
) -> AsyncIterator[Rig]:
    drone, client = sessions
    rig = await start_rig(drone, client, make_daemon_config(tmp_path), plan_cache)
    try:
        yield rig
    finally:
        await stop_rig(rig)


# ---- the cases ----------------------------------------------------------------------------


def test_there_are_at_least_30_kinds_of_bad_input() -> None:
    ids = [case.id for case in SURVEY_CASES] + [f"command-{c.id}" for c in COMMAND_CASES]
    assert len(set(ids)) == len(ids) >= 30 + 5


def check_refusal(error: Any, case: Bad) -> None:
    assert error is not None, case
    assert (error.code, error.field) == (case.code, case.field), error
    assert case.says.lower() in error.message.lower(), error.message


def _json_object(payload: bytes) -> bool:
    try:
        return isinstance(json.loads(payload), dict)
    except ValueError:
        return False


def _grid_refusal(payload: bytes, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> str:
    """``onboard grid`` on the payload: exit 2 and the one line it printed."""
    from onboard.cli import main

    path = tmp_path / "request.json"
    path.write_bytes(payload)
    capsys.readouterr()
    assert main(["grid", str(path), "--home", ",".join(map(str, HOME))]) == 2
    return capsys.readouterr().err.strip()


@pytest.mark.parametrize("case", SURVEY_CASES, ids=lambda case: case.id)
async def test_bad_survey_request(
    rig: Rig, case: Bad, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The daemon's refusal, and the ground agrees: ``onboard grid`` on the same payload
    exits 2 with the daemon's field and message (vertex caps, coordinate ranges, sizes).
    A payload that is not a JSON object is refused by grid's file reader (intake) in its
    own words before any decoding, so only JSON objects are compared."""
    payload = million_vertices() if case.payload == b"<million_vertices>" else case.payload
    reply = await rig.submit(payload)
    assert reply.accepted is False and reply.mission_id is None, reply
    check_refusal(reply.error, case)
    rig.assert_unchanged()
    if case.payload == b"<million_vertices>" or _json_object(payload):
        assert reply.error is not None
        expected = f"{reply.error.field or 'request'}: {reply.error.message}"
        assert _grid_refusal(payload, tmp_path, capsys) == expected
    await rig.assert_still_serving()


@pytest.mark.parametrize("case", COMMAND_CASES, ids=lambda case: case.id)
async def test_bad_command(rig: Rig, case: Bad) -> None:
    reply = await rig.command_raw(case.payload)
    assert reply.ok is False and reply.status is None and reply.plan is None, reply
    check_refusal(reply.error, case)
    rig.assert_unchanged()
    await rig.assert_still_serving()


async def test_unknown_command_through_the_client(rig: Rig) -> None:
    reply = await rig.command("takeoff")
    assert not reply.ok
    check_refusal(reply.error, Bad("", b"", "unknown_command", "command", "one of start, abort"))
    rig.assert_unchanged()


async def test_a_stale_mission_id_does_not_touch_the_current_mission(rig: Rig) -> None:
    """A ground station that missed a mission change cannot start or abort the new one."""
    reply = await rig.submit(req())
    assert reply.accepted and reply.mission_id
    await rig.wait_state(MissionState.READY)
    mission = rig.daemon.mission
    assert mission is not None
    for name in ("start", "abort"):
        refused = await rig.command(name, STALE_MISSION)
        assert not refused.ok
        check_refusal(refused.error, Bad("", b"", "not_ready", "mission_id", STALE_MISSION))
    assert rig.daemon.state is MissionState.READY and rig.daemon.mission is mission
    assert not mission.start_requested.is_set() and not mission.abort_requested.is_set()
    # Bad input while a mission is READY is refused as busy and leaves it alone, too.
    busy = await rig.submit(b"not json")
    assert not busy.accepted and busy.error is not None and busy.error.code == "busy"
    assert rig.daemon.mission is mission and len(rig.recorders) == 1
    aborted = await rig.command("abort", reply.mission_id)
    assert aborted.ok
    await rig.wait_state(MissionState.IDLE)
    assert rig.vehicle.commands == [] and not rig.vehicle.armed


async def test_a_million_vertices_with_the_size_cap_at_its_maximum(
    sessions: tuple[zenoh.Session, GroundClient], plan_cache: dict[str, Any], tmp_path: Path
) -> None:
    """With max_request_bytes raised to 64 MiB the 8 MB ring reaches the decoder, which
    must refuse it on the vertex count before walking the vertices."""
    drone, client = sessions
    config = make_daemon_config(tmp_path, max_request_bytes=64 * 1024 * 1024)
    rig = await start_rig(drone, client, config, plan_cache)
    try:
        payload = million_vertices()
        assert len(payload) > 6_000_000
        started = time.perf_counter()
        reply = await rig.submit(payload)
        elapsed = time.perf_counter() - started
        print(f"10^6-vertex polygon ({len(payload) / 1e6:.1f} MB) refused in {elapsed:.3f} s")
        assert not reply.accepted
        check_refusal(reply.error, Bad("", b"", "too_large", "area_ned", "1000000 vertices"))
        rig.assert_unchanged()
        await rig.assert_still_serving()
    finally:
        await stop_rig(rig)


def test_the_one_decoder_gives_every_refusal_the_daemon_sends() -> None:
    """``mission.request.admit_request`` alone (no bus, no daemon) refuses each case with the
    code, field and message the daemon replies: ``onboard grid`` runs the same function.
    The survey room's geofence refusals come out as ``geofence``, without reading messages."""
    config = make_daemon_config(Path("/nonexistent"))
    for case in SURVEY_CASES:
        payload = million_vertices() if case.payload == b"<million_vertices>" else case.payload
        with pytest.raises(RequestError) as caught:
            admit_request(payload, config, CAMERAS, HOME)
        check_refusal(caught.value, case)


async def test_user_text_cannot_turn_a_refusal_into_a_geofence_one(rig: Rig) -> None:
    reply = await rig.submit(req(camera="geofence-cam"))
    assert not reply.accepted
    check_refusal(reply.error, Bad("", b"", "invalid", "camera", "unknown camera 'geofence-cam'"))
    rig.assert_unchanged()
