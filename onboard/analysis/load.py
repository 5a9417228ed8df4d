"""A recording's messages, decoded once into arrays and records the metrics can use.

Decoding is lenient on purpose: the file is evidence of a flight, so a message that does
not decode (an older daemon, a NaN written as null) is counted and skipped, never a reason
to refuse the whole report.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from io import BufferedReader, BytesIO
from pathlib import Path
from typing import Any, TypeVar

import msgspec
import numpy as np
from mcap.records import Chunk
from mcap.stream_reader import StreamReader, breakup_chunk

from onboard.analysis.metrics import FloatArray
from onboard.analysis.plan import PlanRecordError, trajectory_from_record
from onboard.comms.messages import (
    CameraFeedback,
    Event,
    FlightModeRecord,
    PlanRecord,
    StateTransition,
    SurveyRequest,
    TriggerRecord,
    ViewpointsRecord,
)
from onboard.config import Config, ConfigError, config_from_dict
from onboard.planning.trajectory import PiecewiseThrustTrajectory
from onboard.record.channels import Topic
from onboard.record.reader import MAX_RECORD_BYTES, RecordedMessage, Recording, read_recording
from onboard.survey.camera import Camera

T = TypeVar("T")
R = TypeVar("R", FlightModeRecord, StateTransition)

LOG_WARNING = 3  # foxglove.Log level: 3 WARNING, 4 ERROR, 5 FATAL


@dataclass(frozen=True)
class Samples:
    """Time-stamped vectors: ``t`` (N,) UNIX s, ``values`` (N, D); NaN where unknown."""

    t: FloatArray
    values: FloatArray

    @classmethod
    def empty(cls, width: int) -> Samples:
        return cls(np.zeros(0), np.zeros((0, width)))

    def __len__(self) -> int:
        return int(self.t.size)


@dataclass(frozen=True)
class SetpointSamples:
    t_traj: FloatArray
    send_time: FloatArray
    position: FloatArray
    velocity: FloatArray
    late_s: FloatArray
    send_monotonic_s: FloatArray  # NaN in recordings from before the field

    def __len__(self) -> int:
        return int(self.send_time.size)


@dataclass
class FlightData:
    """Everything the analysis reads from one recording."""

    recording: Recording
    size_bytes: int
    usable_bytes: int | None
    """End of the last complete record (where a truncated file stops being usable)."""
    request: SurveyRequest | None
    config: Config | None
    camera: Camera | None
    viewpoints: ViewpointsRecord | None
    plan: PlanRecord | None
    trajectory: PiecewiseThrustTrajectory | None
    setpoints: SetpointSamples
    telemetry_position: Samples
    telemetry_velocity: Samples
    yaw_deg: Samples
    battery: Samples
    """(percent, voltage)"""
    modes: list[FlightModeRecord]
    triggers: list[TriggerRecord]
    feedback: list[CameraFeedback]
    states: list[StateTransition]
    events: list[Event]
    log_warnings: list[tuple[float, int, str]]
    undecodable: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def first_time(self) -> float:
        messages = self.recording.messages
        return min(m.log_time_ns for m in messages) / 1e9 if messages else math.nan

    @property
    def last_time(self) -> float:
        messages = self.recording.messages
        return max(m.log_time_ns for m in messages) / 1e9 if messages else math.nan


def usable_bytes(source: bytes) -> int:
    """Byte offset just past the last record the reader can use.

    The reader keeps every record up to the first broken one; this walks the same bytes the
    same way and notes where that is, so the report can say where a truncated file was cut.
    """
    buffered = BufferedReader(BytesIO(source))
    reader = StreamReader(buffered, emit_chunks=True, record_size_limit=MAX_RECORD_BYTES)
    good = 0
    records = reader.records
    while True:
        try:
            record = next(records)
        except StopIteration:
            return buffered.tell()
        except Exception:
            return good
        if isinstance(record, Chunk):
            try:
                breakup_chunk(record, validate_crc=True)
            except Exception:
                return good
        good = buffered.tell()


def _decode_all(
    messages: list[RecordedMessage], message_type: type[T], undecodable: dict[str, int]
) -> list[T]:
    out: list[T] = []
    for message in messages:
        try:
            out.append(message.decode_as(message_type))
        except (msgspec.ValidationError, msgspec.DecodeError):
            undecodable[message.topic] = undecodable.get(message.topic, 0) + 1
    return out


def _number(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return math.nan
    return float(value)


def _vector(value: Any, width: int = 3) -> list[float]:
    if not isinstance(value, (list, tuple)) or len(value) != width:
        return [math.nan] * width
    return [_number(v) for v in value]


Fields = tuple[tuple[str, int], ...]
"""Which keys of a JSON message make one row: (key, width), width 1 for a number."""

SETPOINT_FIELDS: Fields = (
    ("t", 1),
    ("send_time", 1),
    ("position_ned", 3),
    ("velocity_ned", 3),
    ("late_s", 1),
    ("send_monotonic_s", 1),
)
POSITION_VELOCITY_FIELDS: Fields = (("time", 1), ("position_ned", 3), ("velocity_ned", 3))
YAW_FIELDS: Fields = (("time", 1), ("yaw_deg", 1))
BATTERY_FIELDS: Fields = (("time", 1), ("remaining_percent", 1), ("voltage_v", 1))


def _row(document: dict[str, Any], fields: Fields) -> list[float]:
    row: list[float] = []
    for key, width in fields:
        value = document.get(key)
        row += [_number(value)] if width == 1 else _vector(value, width)
    return row


def _rows(
    messages: list[RecordedMessage], fields: Fields, undecodable: dict[str, int]
) -> FloatArray:
    """One row of numbers per message, read leniently: a missing or malformed field is NaN,
    a message that is not a JSON object is counted as undecodable and skipped."""
    rows: list[list[float]] = []
    for message in messages:
        try:
            document = json.loads(message.data)
        except ValueError:
            document = None
        if not isinstance(document, dict):
            undecodable[message.topic] = undecodable.get(message.topic, 0) + 1
            continue
        rows.append(_row(document, fields))
    width = sum(w for _, w in fields)
    return np.asarray(rows, dtype=float).reshape(-1, width)


def _sorted_rows(
    recording: Recording, topic: str, fields: Fields, undecodable: dict[str, int], column: int
) -> FloatArray:
    rows = _rows(recording.topic(topic), fields, undecodable)
    return rows[np.argsort(rows[:, column], kind="stable")]


def _camera_for(
    request: SurveyRequest | None,
    config: Config | None,
    viewpoints: ViewpointsRecord | None,
    notes: list[str],
) -> Camera | None:
    """The camera the survey was planned for: the request's (a spec or a library name), or
    the configured default, looked up in this machine's camera library."""
    from onboard.cameras import load_camera_library
    from onboard.survey.errors import SurveyError
    from onboard.tasking import resolve_camera

    if request is None or config is None:
        return None
    try:
        return resolve_camera(request.camera, config, load_camera_library())
    except (SurveyError, ConfigError) as error:
        name = viewpoints.camera if viewpoints is not None else request.camera
        notes.append(f"camera {name!r} not resolved here ({error}); no footprints")
        return None


def _open(source: str | Path | Recording) -> tuple[Recording, int, int | None]:
    """The recording, its size and where its usable bytes end (None: not known)."""
    if isinstance(source, Recording):
        path = source.path
        size = path.stat().st_size if path is not None and path.exists() else 0
        usable: int | None = size if source.complete else None
        if path is not None and not source.complete:
            usable = usable_bytes(path.read_bytes())
        return source, size, usable
    # One read of the file serves the reader and the truncation scan, so a file still
    # being written (a live mission) cannot change size between the two.
    raw = Path(source).read_bytes()
    recording = read_recording(BytesIO(raw))
    recording.path = Path(source)
    return recording, len(raw), len(raw) if recording.complete else usable_bytes(raw)


def _last(
    recording: Recording, topic: str, message_type: type[T], undecodable: dict[str, int]
) -> T | None:
    """The last decodable message on ``topic`` (a re-plan records a newer one)."""
    decoded = _decode_all(recording.topic(topic), message_type, undecodable)
    return decoded[-1] if decoded else None


def _request(recording: Recording, undecodable: dict[str, int]) -> SurveyRequest | None:
    """The request as received, else as the file's metadata holds it."""
    request = _last(recording, Topic.REQUEST, SurveyRequest, undecodable)
    if request is not None:
        return request
    raw = recording.metadata_json("request")
    if raw is None:
        return None
    try:
        return msgspec.convert(raw, SurveyRequest)
    except msgspec.ValidationError:
        undecodable["metadata:request"] = 1
        return None


def _config(recording: Recording, notes: list[str]) -> Config | None:
    raw = recording.metadata_json("config")
    if raw is None:
        return None
    try:
        return config_from_dict(raw)
    except ConfigError as error:
        notes.append(f"recorded config not readable here ({error})")
        return None


def _trajectory(plan: PlanRecord | None, notes: list[str]) -> PiecewiseThrustTrajectory | None:
    if plan is None:
        return None
    try:
        return trajectory_from_record(plan)
    except PlanRecordError as error:
        notes.append(str(error))
        return None


def _setpoints(recording: Recording, undecodable: dict[str, int]) -> SetpointSamples:
    sp = _sorted_rows(recording, Topic.SETPOINT, SETPOINT_FIELDS, undecodable, column=1)
    return SetpointSamples(sp[:, 0], sp[:, 1], sp[:, 2:5], sp[:, 5:8], sp[:, 8], sp[:, 9])


def _log_warnings(recording: Recording) -> list[tuple[float, int, str]]:
    """(UNIX time, level, text) of every log line at WARNING or above."""
    warnings: list[tuple[float, int, str]] = []
    for message in recording.topic(Topic.LOG):
        try:
            document = json.loads(message.data)
        except ValueError:
            continue
        level = document.get("level") if isinstance(document, dict) else None
        if isinstance(level, int) and level >= LOG_WARNING:
            warnings.append((message.log_time_ns / 1e9, level, str(document.get("message"))))
    return warnings


def _records_by_time(
    recording: Recording, topic: str, message_type: type[R], undecodable: dict[str, int]
) -> list[R]:
    return sorted(
        _decode_all(recording.topic(topic), message_type, undecodable), key=lambda r: r.time
    )


def load_flight(source: str | Path | Recording) -> FlightData:
    """Decode one recording (a path, or one already read) for the analysis."""
    recording, size, usable = _open(source)
    undecodable: dict[str, int] = {}
    notes: list[str] = []
    request = _request(recording, undecodable)
    config = _config(recording, notes)
    viewpoints = _last(recording, Topic.VIEWPOINTS, ViewpointsRecord, undecodable)
    plan = _last(recording, Topic.PLAN, PlanRecord, undecodable)
    trajectory = _trajectory(plan, notes)
    setpoints = _setpoints(recording, undecodable)
    pv = _sorted_rows(
        recording, Topic.POSITION_VELOCITY, POSITION_VELOCITY_FIELDS, undecodable, column=0
    )
    attitude = _rows(recording.topic(Topic.ATTITUDE), YAW_FIELDS, undecodable)
    battery = _rows(recording.topic(Topic.BATTERY), BATTERY_FIELDS, undecodable)
    return FlightData(
        recording=recording,
        size_bytes=size,
        usable_bytes=usable,
        request=request,
        config=config,
        camera=_camera_for(request, config, viewpoints, notes),
        viewpoints=viewpoints,
        plan=plan,
        trajectory=trajectory,
        setpoints=setpoints,
        telemetry_position=Samples(pv[:, 0], pv[:, 1:4]),
        telemetry_velocity=Samples(pv[:, 0], pv[:, 4:7]),
        yaw_deg=Samples(attitude[:, 0], attitude[:, 1:2]),
        battery=Samples(battery[:, 0], battery[:, 1:3]),
        modes=_records_by_time(recording, Topic.FLIGHT_MODE, FlightModeRecord, undecodable),
        triggers=_decode_all(recording.topic(Topic.TRIGGER), TriggerRecord, undecodable),
        feedback=_decode_all(recording.topic(Topic.FEEDBACK), CameraFeedback, undecodable),
        states=_records_by_time(recording, Topic.STATE, StateTransition, undecodable),
        events=_decode_all(recording.topic(Topic.EVENTS), Event, undecodable),
        log_warnings=_log_warnings(recording),
        undecodable=undecodable,
        notes=notes,
    )
