"""A recording's messages, decoded once into arrays and records the metrics can use.

Decoding is lenient on purpose: the file is evidence of a flight, so a message that does
not decode (an older daemon, a NaN written as null) is counted and skipped, never a reason
to refuse the whole report.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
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
from onboard.record.reader import MAX_RECORD_BYTES, RecordedMessage, Recording, read_recording
from onboard.survey.camera import Camera

T = TypeVar("T")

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
    buffered = BufferedReader(BytesIO(source))  # type: ignore[arg-type]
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


def _rows(
    messages: list[RecordedMessage],
    extract: Callable[[dict[str, Any]], list[float]],
    width: int,
    undecodable: dict[str, int],
) -> np.ndarray:
    rows: list[list[float]] = []
    for message in messages:
        try:
            document = json.loads(message.data)
        except ValueError:
            undecodable[message.topic] = undecodable.get(message.topic, 0) + 1
            continue
        if not isinstance(document, dict):
            undecodable[message.topic] = undecodable.get(message.topic, 0) + 1
            continue
        rows.append(extract(document))
    return np.asarray(rows, dtype=float).reshape(-1, width)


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


def load_flight(source: str | Path | Recording) -> FlightData:
    """Decode one recording (a path, or one already read) for the analysis."""
    if isinstance(source, Recording):
        recording = source
        path = recording.path
        size = path.stat().st_size if path is not None and path.exists() else 0
        usable: int | None = size if recording.complete else None
        if path is not None and not recording.complete:
            usable = usable_bytes(path.read_bytes())
    else:
        # One read of the file serves the reader and the truncation scan, so a file still
        # being written (a live mission) cannot change size between the two.
        raw = Path(source).read_bytes()
        recording = read_recording(BytesIO(raw))
        recording.path = Path(source)
        size = len(raw)
        usable = size if recording.complete else usable_bytes(raw)
    undecodable: dict[str, int] = {}
    notes: list[str] = []

    requests = _decode_all(recording.topic("/survey/request"), SurveyRequest, undecodable)
    request = requests[-1] if requests else None
    if request is None:
        raw = recording.metadata_json("request")
        if raw is not None:
            try:
                request = msgspec.convert(raw, SurveyRequest)
            except msgspec.ValidationError:
                undecodable["metadata:request"] = 1
    config: Config | None = None
    raw_config = recording.metadata_json("config")
    if raw_config is not None:
        try:
            config = config_from_dict(raw_config)
        except ConfigError as error:
            notes.append(f"recorded config not readable here ({error})")
    viewpoints_list = _decode_all(
        recording.topic("/survey/viewpoints"), ViewpointsRecord, undecodable
    )
    viewpoints = viewpoints_list[-1] if viewpoints_list else None
    plans = _decode_all(recording.topic("/survey/plan"), PlanRecord, undecodable)
    plan = plans[-1] if plans else None
    trajectory = None
    if plan is not None:
        try:
            trajectory = trajectory_from_record(plan)
        except PlanRecordError as error:
            notes.append(str(error))

    sp = _rows(
        recording.topic("/setpoint"),
        lambda d: [
            _number(d.get("t")),
            _number(d.get("send_time")),
            *_vector(d.get("position_ned")),
            *_vector(d.get("velocity_ned")),
            _number(d.get("late_s")),
        ],
        9,
        undecodable,
    )
    order = np.argsort(sp[:, 1], kind="stable")
    sp = sp[order]
    setpoints = SetpointSamples(sp[:, 0], sp[:, 1], sp[:, 2:5], sp[:, 5:8], sp[:, 8])

    pv = _rows(
        recording.topic("/telemetry/position_velocity_ned"),
        lambda d: [
            _number(d.get("time")),
            *_vector(d.get("position_ned")),
            *_vector(d.get("velocity_ned")),
        ],
        7,
        undecodable,
    )
    pv = pv[np.argsort(pv[:, 0], kind="stable")]
    attitude = _rows(
        recording.topic("/telemetry/attitude"),
        lambda d: [_number(d.get("time")), _number(d.get("yaw_deg"))],
        2,
        undecodable,
    )
    battery = _rows(
        recording.topic("/telemetry/battery"),
        lambda d: [
            _number(d.get("time")),
            _number(d.get("remaining_percent")),
            _number(d.get("voltage_v")),
        ],
        3,
        undecodable,
    )
    log_warnings: list[tuple[float, int, str]] = []
    for message in recording.topic("/log"):
        try:
            document = json.loads(message.data)
        except ValueError:
            continue
        level = document.get("level") if isinstance(document, dict) else None
        if isinstance(level, int) and level >= LOG_WARNING:
            log_warnings.append((message.log_time_ns / 1e9, level, str(document.get("message"))))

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
        modes=sorted(
            _decode_all(recording.topic("/telemetry/flight_mode"), FlightModeRecord, undecodable),
            key=lambda r: r.time,
        ),
        triggers=_decode_all(recording.topic("/camera/trigger"), TriggerRecord, undecodable),
        feedback=_decode_all(recording.topic("/camera/feedback"), CameraFeedback, undecodable),
        states=sorted(
            _decode_all(recording.topic("/state"), StateTransition, undecodable),
            key=lambda r: r.time,
        ),
        events=_decode_all(recording.topic("/events"), Event, undecodable),
        log_warnings=log_warnings,
        undecodable=undecodable,
        notes=notes,
    )
