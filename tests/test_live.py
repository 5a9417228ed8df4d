"""The Foxglove live view, spoken to as Foxglove does: WebSocket, its protocol, its schemas.

A client written from the protocol specification (serverInfo, advertise, subscribe, binary
messageData: opcode 1, subscription id, timestamp, payload) against the real foxglove-sdk
server, alone and teed from a real daemon (simulator, MAVSDK, Zenoh). The subprotocol is
the one foxglove-sdk 0.30 serves: ``foxglove.sdk.v1`` (it answers HTTP 400 to a client
offering only the older ``foxglove.websocket.v1``).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import socket
import struct
import subprocess
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
import websockets
from daemon_harness import request_json, running_daemon

from onboard.comms.client import GroundClient
from onboard.record import foxglove
from onboard.record.channels import CHANNELS
from onboard.record.live import LiveView, LiveViewError
from onboard.sim import SimulatedAutopilot
from onboard.testing.ports import free_port

SUBPROTOCOL = "foxglove.sdk.v1"


# ---- NED/FRD -> ENU/FLU, exactly ------------------------------------------------------------


def _rotation(q_wxyz: tuple[float, float, float, float]) -> np.ndarray:
    w, x, y, z = q_wxyz
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _r_ned_frd(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """Rz(yaw) Ry(pitch) Rx(roll), built from elementary rotations (aerospace Z-Y-X)."""
    r, p, y = np.radians([roll_deg, pitch_deg, yaw_deg])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    return rz @ ry @ rx


ENU_FROM_NED = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]])
FRD_FROM_FLU = np.diag([1, -1, -1])


@pytest.mark.parametrize(
    ("roll", "pitch", "yaw"), [(0, 0, 0), (0, 0, 90), (5, 10, 30), (-20, 35, -135), (170, -80, 200)]
)
def test_attitude_ned_frd_to_enu_flu(roll: float, pitch: float, yaw: float) -> None:
    q_ned = foxglove.quaternion_from_euler_deg(roll, pitch, yaw)
    np.testing.assert_allclose(_rotation(q_ned), _r_ned_frd(roll, pitch, yaw), atol=1e-12)
    q = foxglove.quaternion_enu_flu(q_ned)
    expected = ENU_FROM_NED @ _r_ned_frd(roll, pitch, yaw) @ FRD_FROM_FLU
    np.testing.assert_allclose(_rotation((q.w, q.x, q.y, q.z)), expected, atol=1e-12)
    assert math.isclose(q.w**2 + q.x**2 + q.y**2 + q.z**2, 1.0, rel_tol=1e-12)


def test_known_headings_in_enu() -> None:
    """Facing east in NED (yaw 90) is ENU's x axis: identity. Facing north is ENU yaw +90.
    Nose 10 degrees up: the body's forward axis climbs (ENU z > 0)."""
    east = foxglove.quaternion_enu_flu(foxglove.quaternion_from_euler_deg(0, 0, 90))
    assert (east.w, east.x, east.y, east.z) == pytest.approx((1, 0, 0, 0), abs=1e-12)
    north = foxglove.quaternion_enu_flu(foxglove.quaternion_from_euler_deg(0, 0, 0))
    h = math.sqrt(0.5)
    assert (north.w, north.x, north.y, north.z) == pytest.approx((h, 0, 0, h), abs=1e-12)
    up = foxglove.quaternion_enu_flu(foxglove.quaternion_from_euler_deg(0, 10, 90))
    forward = _rotation((up.w, up.x, up.y, up.z)) @ [1, 0, 0]
    np.testing.assert_allclose(
        forward, [math.cos(math.radians(10)), 0, math.sin(math.radians(10))], atol=1e-12
    )


def test_pose_without_a_finite_attitude_stays_level() -> None:
    pose = foxglove.pose(0, (1.0, 2.0, -3.0), foxglove.quaternion_from_euler_deg(math.nan, 0, 0))
    assert pose is not None and pose.pose.orientation == foxglove.Quaternion(x=0, y=0, z=0, w=1)


# ---- a Foxglove protocol client -------------------------------------------------------------


class FoxgloveClient:
    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.server_info: dict[str, Any] = {}
        self.channels: dict[int, dict[str, Any]] = {}
        self.statuses: list[dict[str, Any]] = []
        self.subscriptions: dict[int, dict[str, Any]] = {}
        self.messages: list[tuple[str, int, bytes]] = []  # topic, timestamp ns, payload

    async def _receive(self, timeout_s: float) -> None:
        frame = await asyncio.wait_for(self.ws.recv(), timeout_s)
        if isinstance(frame, bytes):
            assert frame[0] == 1, f"unexpected binary opcode {frame[0]}"
            subscription, timestamp = struct.unpack_from("<IQ", frame, 1)
            topic = self.subscriptions[subscription]["topic"]
            self.messages.append((topic, timestamp, frame[13:]))
            return
        message = json.loads(frame)
        if message["op"] == "serverInfo":
            self.server_info = message
        elif message["op"] == "advertise":
            self.channels.update({c["id"]: c for c in message["channels"]})
        elif message["op"] == "status":
            self.statuses.append(message)

    async def handshake(self, topics: int, timeout_s: float = 5.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not self.server_info or len(self.channels) < topics:
            await self._receive(max(0.01, deadline - time.monotonic()))

    async def subscribe_all(self) -> None:
        subscriptions = [{"id": i, "channelId": c} for i, c in enumerate(self.channels, start=1)]
        self.subscriptions = {s["id"]: self.channels[s["channelId"]] for s in subscriptions}
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    async def pump(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                await self._receive(left)
            except asyncio.TimeoutError:
                return

    async def until_topics(self, topics: set[str], timeout_s: float) -> set[str]:
        deadline = time.monotonic() + timeout_s
        while not topics <= self.seen() and (left := deadline - time.monotonic()) > 0:
            try:
                await self._receive(left)
            except asyncio.TimeoutError:
                break
        return self.seen()

    def seen(self) -> set[str]:
        return {topic for topic, _t, _p in self.messages}


@contextlib.asynccontextmanager
async def connect(url: str) -> AsyncIterator[FoxgloveClient]:
    async with websockets.connect(url, subprotocols=[SUBPROTOCOL]) as ws:  # type: ignore[list-item]
        client = FoxgloveClient(ws)
        await client.handshake(len(CHANNELS))
        yield client


def validate(client: FoxgloveClient) -> dict[str, list[Any]]:
    """Every message received decodes as JSON and validates against its channel's schema."""
    by_topic: dict[str, list[Any]] = {}
    schemas = {c["topic"]: json.loads(c["schema"]) for c in client.channels.values()}
    for topic, _t, payload in client.messages:
        message = json.loads(payload)
        validator = jsonschema.validators.validator_for(
            schemas[topic], default=jsonschema.Draft202012Validator
        )
        validator(schemas[topic]).validate(message)
        by_topic.setdefault(topic, []).append(message)
    return by_topic


@pytest.fixture
def live() -> AsyncIterator[LiveView]:
    view = LiveView("127.0.0.1", 0, name="test")
    yield view
    view.close()


async def test_it_advertises_the_recordings_channels_with_their_schemas(live: LiveView) -> None:
    async with connect(live.url) as client:
        assert client.server_info["capabilities"] == []  # no publish, services, parameters
        advertised = {c["topic"]: c for c in client.channels.values()}
        assert set(advertised) == set(CHANNELS)
        for topic, spec in CHANNELS.items():
            channel = advertised[topic]
            assert channel["encoding"] == "json"
            assert channel["schemaEncoding"] == "jsonschema"
            assert channel["schemaName"] == spec.schema_name
            assert channel["schema"].encode() == spec.schema_bytes  # the recording's bytes
        assert not live.write("/pose", foxglove.pose(1, (0.0, 0.0, 0.0)))  # nobody subscribed
        await client.subscribe_all()
        await client.pump(0.3)
        sent = foxglove.pose(
            123_000_000_007, (1.0, 2.0, -3.0), foxglove.quaternion_from_euler_deg(0, 0, 0)
        )
        assert sent is not None
        assert live.write("/pose", sent, log_time_ns=5_000_000_000)
        assert live.write("/log", foxglove.log(7, "warning", "battery low"))
        await client.until_topics({"/pose", "/log"}, 3.0)
        messages = validate(client)
        assert messages["/pose"] == [
            json.loads(
                json.dumps(
                    {
                        "timestamp": {"sec": 123, "nsec": 7},
                        "frame_id": "map",
                        "pose": {
                            "position": {"x": 2.0, "y": 1.0, "z": 3.0},
                            "orientation": {
                                "x": 0.0,
                                "y": 0.0,
                                "z": math.sqrt(0.5),
                                "w": math.sqrt(0.5),
                            },
                        },
                    }
                )
            )
        ]
        assert messages["/log"][0]["level"] == 3 and messages["/log"][0]["message"] == "battery low"
        assert [t for topic, t, _p in client.messages if topic == "/pose"] == [5_000_000_000]
    with pytest.raises(KeyError, match="/nope"):
        live.write("/nope", foxglove.log(0, "info", "x"))
    with pytest.raises(TypeError, match="/pose takes PoseInFrame"):
        live.write("/pose", foxglove.log(0, "info", "x"))


async def test_a_client_cannot_publish_call_or_set_anything(live: LiveView) -> None:
    async with connect(live.url) as client:
        await client.subscribe_all()
        sends = [
            {
                "op": "advertise",
                "channels": [
                    {"id": 1, "topic": "/command", "encoding": "json", "schemaName": "Command"}
                ],
            },
            {"op": "setParameters", "parameters": [{"name": "abort", "value": True}]},
            {"op": "getParameters", "parameterNames": [], "id": "p"},
            {"op": "subscribeConnectionGraph"},
            {"op": "fetchAsset", "uri": "file:///etc/passwd", "requestId": 1},
        ]
        for message in sends:
            await client.ws.send(json.dumps(message))
        body = json.dumps({"command": "abort"}).encode()
        await client.ws.send(struct.pack("<BI", 1, 1) + body)  # client message data
        await client.ws.send(struct.pack("<BII", 2, 1, 1) + struct.pack("<I", 4) + b"json" + body)
        await client.pump(0.5)
        errors = [s for s in client.statuses if s["level"] == 2]
        assert len(errors) >= len(sends), client.statuses
        assert any("clientPublish" in s["message"] for s in errors)
        # the channels are the server's own, and it still serves this client
        assert {c["topic"] for c in client.channels.values()} == set(CHANNELS)
        assert live.write("/log", foxglove.log(1, "info", "still here"))
        assert "/log" in await client.until_topics({"/log"}, 3.0)


def test_a_taken_port_is_a_clear_error(live: LiveView) -> None:
    with pytest.raises(LiveViewError, match=r"live.host/live.port: .*127.0.0.1:\d+"):
        LiveView("127.0.0.1", live.port)


# ---- teed from a real daemon ----------------------------------------------------------------

PLANNING_TOPICS = {
    "/survey/request",
    "/survey/viewpoints",
    "/survey/plan",
    "/path/planned",
    "/state",
    "/status",
    "/events",
    "/log",
}
TELEMETRY_TOPICS = {"/pose", "/location", "/telemetry/position_velocity_ned", "/telemetry/attitude"}


async def test_a_daemon_streams_its_recording_live(tmp_path: Path, live: LiveView) -> None:
    async with running_daemon(tmp_path) as flight:
        flight.daemon.live = live
        async with connect(live.url) as client:
            await client.subscribe_all()
            await client.until_topics({"/pose", "/telemetry/attitude"}, 10.0)
            reply = await flight.daemon.on_survey(request_json(start=False).encode())
            assert reply.accepted, reply
            await flight.wait_state("READY", timeout_s=60.0)
            seen = await client.until_topics(PLANNING_TOPICS | TELEMETRY_TOPICS, 10.0)
            assert seen >= PLANNING_TOPICS | TELEMETRY_TOPICS, seen
            # a client's publish attempt changes nothing on the daemon
            await client.ws.send(
                json.dumps(
                    {
                        "op": "advertise",
                        "channels": [
                            {"id": 1, "topic": "/command", "encoding": "json", "schemaName": "x"}
                        ],
                    }
                )
            )
            await client.ws.send(struct.pack("<BI", 1, 1) + b'{"command":"abort"}')
            await client.pump(0.5)
            assert flight.daemon.state.value == "READY"
            assert flight.daemon.live is live
            messages = validate(client)
        await flight.daemon.on_command(_abort())
    viewpoints = messages["/survey/viewpoints"][0]["viewpoints"]
    assert len(viewpoints) > 4
    assert len(messages["/path/planned"][0]["poses"]) == 500
    # /pose carries the attitude PX4 reports, in ENU/FLU
    attitude = messages["/telemetry/attitude"][-1]
    expected = foxglove.quaternion_enu_flu(
        foxglove.quaternion_from_euler_deg(
            attitude["roll_deg"], attitude["pitch_deg"], attitude["yaw_deg"]
        )
    )
    got = messages["/pose"][-1]["pose"]["orientation"]
    dot = abs(
        expected.w * got["w"]
        + expected.x * got["x"]
        + expected.y * got["y"]
        + expected.z * got["z"]
    )
    assert dot > math.cos(math.radians(2.0) / 2)  # within 2 degrees (samples interleave)


def _abort() -> Any:
    from onboard.comms.messages import Command

    return Command(command="abort")


# ---- the daemon as a process: off serves nothing, on serves -----------------------------


def _port_open(port: int) -> bool:
    with socket.socket() as sock:
        sock.settimeout(0.5)
        return sock.connect_ex(("127.0.0.1", port)) == 0


async def test_the_daemon_serves_the_live_view_only_when_enabled(tmp_path: Path) -> None:
    for enabled in (False, True):
        mavlink, zenoh_port, live_port = (
            free_port(),
            free_port(),
            free_port(),
        )
        config = tmp_path / f"live-{enabled}.toml"
        # off: only the port is set, ``enabled`` keeps its default
        live = f"[live]\nport = {live_port}\n" + ("enabled = true\n" if enabled else "")
        config.write_text(
            f'vehicle_id = "test1"\n[vehicle]\nconnection_url = "udpin://127.0.0.1:{mavlink}"\n'
            f"[record]\ndirectory = {json.dumps(str(tmp_path))}\n"
            f'[zenoh]\nlisten = ["tcp/127.0.0.1:{zenoh_port}"]\n{live}'
        )
        sim = SimulatedAutopilot(local_port=0, target=("127.0.0.1", mavlink))
        sim.start()
        log = (tmp_path / f"daemon-{enabled}.log").open("wb")
        process = subprocess.Popen(
            [sys.executable, "-m", "onboard.cli", "daemon", "--config", str(config)],
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        try:
            await asyncio.to_thread(_wait_up, zenoh_port)
            if not enabled:
                assert not _port_open(live_port)
                continue
            async with connect(f"ws://127.0.0.1:{live_port}") as client:
                assert {c["topic"] for c in client.channels.values()} == set(CHANNELS)
                await client.subscribe_all()
                assert "/pose" in await client.until_topics({"/pose"}, 10.0)
                validate(client)
        finally:
            process.terminate()
            await asyncio.to_thread(process.wait, 30)
            log.close()
            sim.stop()
    assert "live view on ws://127.0.0.1:" in (tmp_path / "daemon-True.log").read_text()


def _wait_up(zenoh_port: int, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with GroundClient([f"tcp/127.0.0.1:{zenoh_port}"], vehicle_id="test1") as client:
                if client.status(timeout_s=1.0) is not None:
                    return
        except Exception:
            time.sleep(0.3)
    raise AssertionError("daemon did not come up")


# ---- the Foxglove layout shipped in config/ ------------------------------------------------


def _panels(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) >= {"first", "second", "direction"}, node
    assert node["direction"] in ("row", "column")
    return _panels(node["first"]) + _panels(node["second"])


def test_the_layout_arranges_the_panels_on_recorded_topics() -> None:
    from onboard.config import REPO_CONFIG_DIR

    layout = json.loads((REPO_CONFIG_DIR / "foxglove-layout.json").read_text())
    panels = _panels(layout["layout"])
    assert sorted(panels) == sorted(layout["configById"])  # every panel placed, once
    kinds = {panel.split("!")[0] for panel in panels}
    assert kinds == {"3D", "map", "StateTransitions", "RawMessages", "RosOut"}
    config = layout["configById"]
    three_d = config["3D!onboard3d"]
    assert set(three_d["topics"]) == {"/pose", "/path/planned"}
    assert three_d["followTf"] == foxglove.FRAME
    assert config["map!onboardmap"]["followTopic"] == "/location"
    assert config["RosOut!onboardlog"]["topicToRender"] == "/log"
    referenced = [
        *three_d["topics"],
        config["map!onboardmap"]["followTopic"],
        config["RawMessages!onboardstatus"]["topicPath"],
        config["RosOut!onboardlog"]["topicToRender"],
        *(p["value"].split(".")[0] for p in config["StateTransitions!onboardstate"]["paths"]),
    ]
    assert set(referenced) <= set(CHANNELS), set(referenced) - set(CHANNELS)
    for path in config["StateTransitions!onboardstate"]["paths"]:
        topic, field = path["value"].split(".")
        assert field in CHANNELS[topic].message_type.__struct_fields__


# ---- the daemon's tee, against fakes ------------------------------------------------------


class _Sink:
    def __init__(self, fail: bool = False) -> None:
        self.fail = fail
        self.messages: list[tuple[str, Any]] = []

    def write(self, topic: str, message: Any, log_time_ns: int | None = None) -> bool:
        if self.fail:
            raise RuntimeError("socket gone")
        self.messages.append((topic, message))
        return True


class _Bus:
    def __init__(self) -> None:
        self.events: list[Any] = []

    def start(self, *_args: Any) -> None: ...

    def publish_status(self, status: Any) -> None: ...

    def publish_telemetry(self, telemetry: Any) -> None: ...

    def publish_event(self, event: Any) -> None:
        self.events.append(event)

    def close(self) -> None: ...


def _fake_daemon(tmp_path: Path, live: Any) -> tuple[Any, _Bus, list[Any]]:
    from onboard.cameras import load_camera_library
    from onboard.config import config_from_dict
    from onboard.mission.daemon import Daemon
    from onboard.testing.fake_vehicle import FakeVehicle
    from onboard.testing.recorder import MemoryRecorder
    from onboard.vehicle.clock import MonotonicClock

    recorders: list[MemoryRecorder] = []

    def recorder(_mission_id: str, _metadata: Any) -> MemoryRecorder:
        recorders.append(MemoryRecorder())
        return recorders[-1]

    async def never_plans(_job: Any, _limit: float) -> Any:
        await asyncio.Event().wait()

    bus = _Bus()
    daemon = Daemon(
        config_from_dict({"record": {"directory": str(tmp_path)}}),
        vehicle=FakeVehicle(MonotonicClock(), position=(0.0, 0.0, 0.0)),
        bus=bus,  # type: ignore[arg-type]
        recorder_factory=recorder,
        cameras=load_camera_library(),
        planner=never_plans,
        live=live,
    )
    return daemon, bus, recorders


async def test_the_live_view_sees_what_is_recorded_mission_or_not(tmp_path: Path) -> None:
    sink = _Sink()
    daemon, _bus, recorders = _fake_daemon(tmp_path, sink)
    daemon.event("info", "daemon up")  # no mission: nothing is recorded, the view sees it
    assert [topic for topic, _ in sink.messages] == ["/events", "/log"]
    assert recorders == []
    reply = await daemon.on_survey(request_json(start=False).encode())
    assert reply.accepted
    recorded = [topic for topic, _m, _t in recorders[0].messages]
    assert [topic for topic, _ in sink.messages][2:] == recorded
    assert recorded[:2] == ["/survey/request", "/survey/viewpoints"]
    await daemon.on_command(_abort())
    await asyncio.wait_for(daemon._mission_task, 10.0)


async def test_a_failing_live_view_is_switched_off_and_the_recording_goes_on(
    tmp_path: Path,
) -> None:
    daemon, bus, recorders = _fake_daemon(tmp_path, _Sink(fail=True))
    reply = await daemon.on_survey(request_json(start=False).encode())
    assert reply.accepted
    assert daemon.live is None
    assert [e.message for e in bus.events if e.kind == "error"] == [
        "live view failed and is switched off: socket gone"
    ]
    # the failure is in the recording (it failed on the first message), and so is the rest
    recorded = [topic for topic, _m, _t in recorders[0].messages]
    assert recorded[:4] == ["/events", "/log", "/survey/request", "/survey/viewpoints"]
    assert "/state" in recorded
    assert daemon.state.value == "PLANNING"
    await daemon.on_command(_abort())
    await asyncio.wait_for(daemon._mission_task, 10.0)


def test_the_sdks_log_records_reach_our_handlers_through_a_queue(live: LiveView) -> None:
    """The SDK logs from its own threads holding the GIL: our handlers (stderr, journald)
    run on the queue's listener thread instead, so a blocked stderr cannot stall the SDK."""
    import logging
    import threading

    seen: list[tuple[str, str]] = []
    done = threading.Event()

    class Catch(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            if record.name.startswith("foxglove") and "handshake" in record.getMessage():
                seen.append((record.name, threading.current_thread().name))
                done.set()

    handler = Catch()
    logging.getLogger().addHandler(handler)
    try:
        with socket.create_connection(("127.0.0.1", live.port)) as sock:
            sock.sendall(
                b"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\n"
                b"Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                b"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: nope\r\n\r\n"
            )
            assert b"400" in sock.recv(1024).split(b"\r\n")[0]
        assert done.wait(5.0), "the SDK's record never reached the root handlers"
    finally:
        logging.getLogger().removeHandler(handler)
    name, thread = seen[0]
    assert thread == live_logs_thread_name(), (name, thread)


def live_logs_thread_name() -> str:
    from onboard.record import live as live_module

    listener = live_module._sdk_listener
    assert listener is not None and listener._thread is not None  # type: ignore[attr-defined]
    return listener._thread.name  # type: ignore[attr-defined]


def test_the_daemon_flies_without_a_live_view_that_cannot_start(
    live: LiveView, caplog: pytest.LogCaptureFixture
) -> None:
    from onboard.config import config_from_dict
    from onboard.service.serve import _live_view

    assert _live_view(config_from_dict({})) is None  # off by default: nothing is started
    taken = config_from_dict({"live": {"enabled": True, "port": live.port}})
    with caplog.at_level("ERROR", logger="onboard.daemon"):
        assert _live_view(taken) is None
    assert (
        f"live.host/live.port: cannot serve the live view on 127.0.0.1:{live.port}" in caplog.text
    )
    assert "serving without the live view" in caplog.text


def test_live_config_is_checked() -> None:
    from onboard.config import ConfigError, config_from_dict

    with pytest.raises(ConfigError, match=r"live\.port: must be in \[1, 65535\]"):
        config_from_dict({"live": {"port": 70000}})
    with pytest.raises(ConfigError, match=r"live\.host: must not be empty"):
        config_from_dict({"live": {"host": " "}})
    with pytest.raises(ConfigError, match=r"live\.enable: unknown key"):
        config_from_dict({"live": {"enable": True}})
    default = config_from_dict({}).live
    assert (default.enabled, default.host, default.port) == (False, "127.0.0.1", 8765)
    assert default.loopback_only
    assert not config_from_dict({"live": {"host": "0.0.0.0"}}).live.loopback_only
    assert not config_from_dict({"live": {"host": "drone.local"}}).live.loopback_only
