"""Real MCAP files: written by McapRecorder, read back by mcap's reader and by ours."""

from __future__ import annotations

import asyncio
import errno
import io
import json
import math
import re
import time
from pathlib import Path
from typing import IO

import jsonschema
import msgspec
import pytest
from mcap.reader import make_reader
from mcap_contract import MCAP_CONTRACT_TOPICS
from waiting import wait_for_sync

from onboard.comms import messages as m
from onboard.config import Config
from onboard.record import foxglove
from onboard.record.channels import CHANNELS, Topic
from onboard.record.reader import read_recording, validate_recording
from onboard.record.writer import McapRecorder, RecordingError, mission_metadata
from onboard.testing.recorder import MemoryRecorder

REQUEST = m.SurveyRequest(area_ned=[(0.0, 0.0), (100.0, 0.0), (100.0, 80.0)], altitude_m=40.0)
NAN = float("nan")


def samples(i: int = 0) -> dict[str, msgspec.Struct]:
    """One message per channel, with the awkward values flight produces (None, NaN)."""
    t = 1_700_000_000.0 + i * 0.02
    ns = int(t * 1e9)
    return {
        "/survey/request": REQUEST,
        "/survey/viewpoints": m.ViewpointsRecord(
            mission_id="m1",
            viewpoints=[
                m.ViewpointRecord(index=k, position_ned=(k * 10.0, 0.0, -40.0)) for k in range(3)
            ],
            v_blur=3.2,
        ),
        "/survey/plan": m.PlanRecord(
            start_position=(0.0, 0.0, -10.0),
            start_velocity=(0.0, 0.0, 0.0),
            pieces=[m.PlanPiece(dt=0.5, thrust=(2.0, 0.0, -9.81))],
            waypoint_piece_index=[0],
            waypoint_times=[0.5],
            duration_s=0.5,
        ),
        "/setpoint": m.SetpointRecord(
            t=i * 0.02,
            position_ned=(i * 0.1, 0.0, -40.0),
            velocity_ned=(5.0, 0.0, 0.0),
            acceleration_ned=(0.0, 0.0, 0.0),
            send_time=t,
            late_s=0.0004,
        ),
        "/telemetry/position_velocity_ned": m.PositionVelocityNedRecord(
            time=t, position_ned=(i * 0.1, 0.0, -40.0), velocity_ned=(5.0, 0.0, NAN)
        ),
        "/telemetry/attitude": m.AttitudeRecord(time=t, quaternion_wxyz=(1.0, 0.0, 0.0, 0.0)),
        "/telemetry/battery": m.BatteryRecord(time=t, remaining_percent=NAN, voltage_v=None),
        "/telemetry/flight_mode": m.FlightModeRecord(time=t, flight_mode="OFFBOARD", armed=True),
        "/camera/trigger": m.TriggerRecord(
            viewpoint=1,
            planned_time=2.0,
            actual_time=2.004,
            send_time=t,
            position_ned=(10.0, 0.0, -40.0),
            speed=3.1,
        ),
        "/camera/feedback": m.CameraFeedback(time=t, seq=1, time_usec=123456),
        "/state": m.StateTransition(
            time=t, from_state="READY", to_state="PREFLIGHT", reason="start"
        ),
        "/status": m.Status(vehicle_id="d1", state="SURVEY", viewpoint=1, viewpoints=3, time=t),
        "/events": m.Event(time=t, kind="warning", message="wind", data={"speed": 7.5}),
        "/log": foxglove.log(ns, "info", "hello"),
        "/pose": foxglove.pose(ns, (1.0, 2.0, -3.0), (1.0, 0.0, 0.0, 0.0)),  # type: ignore[dict-item]
        "/location": foxglove.location(ns, 47.4, 8.5, 500.0),  # type: ignore[dict-item]
        "/path/planned": foxglove.planned_path(ns, [(0.0, 0.0, -40.0), (10.0, 0.0, -40.0)]),
    }


def record(directory: Path, n: int = 3, **options: object) -> Path:
    metadata = mission_metadata(mission_id="m1", vehicle_id="d1", request=REQUEST, config=Config())
    recorder = McapRecorder(directory, "m1", metadata, **options)  # type: ignore[arg-type]
    for i in range(n):
        for topic, message in samples(i).items():
            assert recorder.write(topic, message)
    summary = recorder.close()
    assert summary.error is None and summary.messages == n * len(CHANNELS)
    assert summary.path is not None
    return summary.path


def test_every_contract_topic_has_a_channel() -> None:
    contract = set(MCAP_CONTRACT_TOPICS)
    assert contract <= set(CHANNELS)
    assert CHANNELS["/log"].schema_name == "foxglove.Log"
    assert CHANNELS["/pose"].schema_name == "foxglove.PoseInFrame"
    assert CHANNELS["/location"].schema_name == "foxglove.LocationFix"
    assert CHANNELS["/path/planned"].schema_name == "foxglove.PosesInFrame"
    assert set(samples()) == set(CHANNELS)


def test_written_file_reads_back_with_mcaps_reader(tmp_path: Path) -> None:
    path = record(tmp_path)
    assert re.fullmatch(r"\d{8}T\d{6}Z_m1\.mcap", path.name)
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        channels = {c.topic: c for c in summary.channels.values()}
        assert all(c.message_encoding == "json" for c in channels.values())
        assert {summary.schemas[c.schema_id].encoding for c in channels.values()} == {"jsonschema"}
        assert summary.statistics is not None and summary.statistics.message_count == 3 * len(
            CHANNELS
        )
        metadata = {r.name: r.metadata for r in reader.iter_metadata()}
        decoded = [(ch.topic, json.loads(msg.data)) for _s, ch, msg in reader.iter_messages()]
    assert json.loads(metadata["request"]["json"])["altitude_m"] == 40.0
    assert json.loads(metadata["config"]["json"])["vehicle_id"] == "drone1"
    assert {"onboard", "mavsdk", "casadi", "clarabel", "zenoh", "mcap", "numpy"} <= set(
        metadata["versions"]
    )
    assert metadata["mission"]["mission_id"] == "m1"
    battery = [d for t, d in decoded if t == "/telemetry/battery"]
    assert battery[0] == {"time": 1_700_000_000.0, "remaining_percent": None, "voltage_v": None}


def test_every_message_validates_against_its_channel_schema(tmp_path: Path) -> None:
    recording = read_recording(record(tmp_path))
    assert recording.complete and recording.error is None
    assert len(recording.messages) == 3 * len(CHANNELS)
    assert validate_recording(recording) == []


def test_validation_catches_a_bad_message(tmp_path: Path) -> None:
    recording = read_recording(record(tmp_path, n=1))
    index = next(i for i, msg in enumerate(recording.messages) if msg.topic == "/setpoint")
    bad = recording.messages[index]
    recording.messages[index] = type(bad)(
        bad.topic,
        bad.channel_id,
        bad.log_time_ns,
        bad.publish_time_ns,
        b'{"t": "soon", "send_time": 1.0}',
    )
    problems = validate_recording(recording)
    assert [p.topic for p in problems] == ["/setpoint"]


@pytest.mark.parametrize(
    "message_type",
    [
        CHANNELS[t].message_type
        for t in CHANNELS
        if not t.startswith(("/log", "/pose", "/location", "/path"))
    ],
)
def test_struct_schemas_accept_nulls_and_refuse_wrong_types(message_type: type) -> None:
    spec = next(s for s in CHANNELS.values() if s.message_type is message_type)
    validator = jsonschema.Draft202012Validator(spec.schema)
    jsonschema.Draft202012Validator.check_schema(spec.schema)
    sample = json.loads(msgspec.json.encode(samples()[spec.topic]))
    validator.validate(sample)
    first_key = next(iter(sample))
    assert not validator.is_valid({**sample, first_key: {"nested": "object"}})


def test_recording_is_readable_while_open_after_a_flush(tmp_path: Path) -> None:
    recorder = McapRecorder(tmp_path, "live", flush_interval_s=0.1)
    for i in range(20):
        recorder.write("/setpoint", samples(i)["/setpoint"])
    assert recorder.path is not None
    deadline = time.monotonic() + 5.0
    while True:  # a power cut now must lose nothing older than flush_interval_s
        recording = read_recording(recorder.path)
        if len(recording.messages) == 20 or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert len(recording.topic("/setpoint")) == 20
    assert not recording.complete and recording.chunks >= 1
    recorder.close()
    assert read_recording(recorder.path).complete


def test_truncated_file_keeps_every_complete_chunk(tmp_path: Path) -> None:
    recorder = McapRecorder(tmp_path, "cut", flush_interval_s=0.05)
    sent = 0
    for _batch in range(6):  # a flush after each batch -> six chunks at least
        flushed = recorder._chunks
        for _ in range(25):
            message = samples(sent)["/setpoint"]
            recorder.write("/setpoint", message, log_time_ns=sent)
            sent += 1
        wait_for_sync(lambda f=flushed: recorder._chunks > f, 5.0, "the next timed flush")
    path = recorder.close().path
    assert path is not None
    data = path.read_bytes()
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 6
    full = [msg.log_time_ns for msg in read_recording(io.BytesIO(data)).messages]
    assert full == list(range(sent))
    previous = 0
    offsets = sorted(
        {c.chunk_start_offset + c.chunk_length for c in chunks}
        | {c.chunk_start_offset + c.chunk_length // 2 for c in chunks}
        | {chunks[0].chunk_start_offset - 1, len(data) - 1, len(data) - 30}
    )
    for offset in offsets:
        recording = read_recording(io.BytesIO(data[:offset]))
        got = [msg.log_time_ns for msg in recording.messages]
        assert got == full[: len(got)], offset  # a prefix, never garbage
        assert len(got) >= previous
        previous = len(got)
        complete_chunks = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= offset]
        expected = sum(
            1
            for t in full
            if any(c.message_start_time <= t <= c.message_end_time for c in complete_chunks)
        )
        assert len(got) == expected, offset
        assert not recording.complete and recording.error
    # mcap's own seeking reader needs the footer: it cannot read these files (hence ours)
    with pytest.raises(Exception):  # noqa: B017 - whichever error mcap raises
        list(make_reader(io.BytesIO(data[: chunks[-1].chunk_start_offset])).iter_messages())


class _FillingDisk(io.RawIOBase):
    """A file on a disk with ``room`` bytes left: then ENOSPC, as the kernel says it."""

    def __init__(self, path: Path, room: int) -> None:
        self._file = open(path, "wb")  # noqa: SIM115
        self._room = room

    def writable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:  # tell() only
        assert (offset, whence) == (0, io.SEEK_CUR)
        return self._file.tell()

    def write(self, data: bytes) -> int:  # type: ignore[override]
        if self._room <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        part = bytes(data[: self._room])
        self._file.write(part)
        self._file.flush()
        self._room -= len(part)
        return len(part)

    def close(self) -> None:
        self._file.close()
        super().close()


async def test_disk_full_surfaces_and_keeps_what_was_written(tmp_path: Path) -> None:
    errors: list[RecordingError] = []
    got_error = asyncio.Event()

    def on_error(error: RecordingError) -> None:
        errors.append(error)
        got_error.set()

    def opener(path: Path) -> IO[bytes]:
        return io.BufferedWriter(_FillingDisk(path, room=12_000), buffer_size=4096)

    recorder = McapRecorder(
        tmp_path,
        "full",
        flush_interval_s=0.05,
        on_error=on_error,
        loop=asyncio.get_running_loop(),
        opener=opener,
    )
    i = 0
    while not got_error.is_set() and i < 20_000:
        recorder.write("/setpoint", samples(i)["/setpoint"], log_time_ns=i)
        i += 1
        if i % 50 == 0:
            await asyncio.sleep(0.06)
    await asyncio.wait_for(got_error.wait(), 5.0)
    assert "No space left" in str(errors[0]) and recorder.error is errors[0]
    assert isinstance(errors[0].__cause__, OSError) and errors[0].__cause__.errno == errno.ENOSPC
    assert recorder.write("/setpoint", samples(0)["/setpoint"]) is False
    summary = recorder.close()
    assert summary.error is not None and summary.dropped >= 1
    assert recorder.path is not None
    recording = read_recording(recorder.path)
    times = [msg.log_time_ns for msg in recording.messages]
    assert recording.chunks >= 1 and times == list(range(len(times)))
    assert validate_recording(recording) == []


def test_a_full_disk_at_start_is_an_error_before_the_mission(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="No space left"):
        McapRecorder(tmp_path, "m1", opener=lambda _path: open("/dev/full", "wb"))  # noqa: SIM115


def test_unwritable_directory_is_an_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(RecordingError, match="cannot create"):
        McapRecorder(blocker / "recordings", "m1")


def test_bad_use_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="mission_id"):
        McapRecorder(tmp_path, "../etc/passwd")
    recorder = McapRecorder(tmp_path, "m1")
    try:
        with pytest.raises(KeyError, match="/nope"):
            recorder.write("/nope", REQUEST)
        with pytest.raises(TypeError, match="SetpointRecord"):
            recorder.write("/setpoint", REQUEST)
    finally:
        recorder.close()
    assert recorder.write("/survey/request", REQUEST) is False  # closed
    second = McapRecorder(tmp_path, "m1")  # same second, same mission: a new file
    assert second.path != recorder.path
    second.close()


def test_memory_recorder_is_a_recorder() -> None:
    """The fake refuses what the MCAP recorder refuses, so a test cannot pass on a topic
    or a message type a flight would reject."""
    recorder = MemoryRecorder(clock_ns=lambda: 7)
    assert recorder.write("/survey/request", REQUEST)
    with pytest.raises(TypeError, match="SetpointRecord"):
        recorder.write("/setpoint", REQUEST)
    with pytest.raises(KeyError, match="/nope"):
        recorder.write("/nope", REQUEST)
    assert recorder.topic("/survey/request") == [REQUEST]
    assert recorder.messages == [("/survey/request", REQUEST, 7)]
    summary = recorder.close()
    assert summary.messages == 1 and summary.error is None
    assert recorder.write("/survey/request", REQUEST) is False  # closed


def test_topic_names_every_channel_once() -> None:
    """Code names topics through ``Topic``: it must name each channel, and only those."""
    names = [value for key, value in vars(Topic).items() if key.isupper()]
    assert sorted(names) == sorted(CHANNELS)
    assert len(set(names)) == len(names)
    assert Topic.SETPOINT == "/setpoint" and Topic.PATH_PLANNED == "/path/planned"


def test_foxglove_conversions() -> None:
    level_north = foxglove.quaternion_enu_flu((1.0, 0.0, 0.0, 0.0))  # nose north, level
    s = math.sqrt(0.5)
    assert (level_north.w, level_north.x, level_north.y, level_north.z) == pytest.approx(
        (s, 0, 0, s)
    )
    east = foxglove.quaternion_enu_flu((s, 0.0, 0.0, s))  # yaw 90 deg in NED: nose east
    assert (east.w, east.x, east.y, east.z) == pytest.approx((1, 0, 0, 0), abs=1e-12)
    p = foxglove.pose(5_000_000_123, (1.0, 2.0, -3.0))
    assert p is not None and (p.pose.position.x, p.pose.position.y, p.pose.position.z) == (
        2.0,
        1.0,
        3.0,
    )
    assert (p.timestamp.sec, p.timestamp.nsec) == (5, 123)
    assert foxglove.pose(0, (NAN, 0.0, 0.0)) is None
    assert foxglove.location(0, NAN, 8.0, 400.0) is None
    assert foxglove.log(0, "warning", "x").level == 3
