"""Every MCAP channel of a recording: topic, schema name, JSON Schema, message type.

The topic names are part of the contract (the analysis, Foxglove layouts and users' scripts
read them); the JSON Schema is written into the file with each channel, so a recording can
be validated without this code. Messages are JSON (``message_encoding`` "json", schema
encoding "jsonschema").
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Final

import msgspec

from onboard.comms import messages as m
from onboard.record import foxglove as fg

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"


def _nullable_numbers(node: Any) -> Any:
    """msgspec writes a NaN float as ``null`` (JSON has no NaN), so every number field in
    our own schemas admits null: the schema then says what the file really holds, and a NaN
    from the autopilot (battery unknown, no fix) reads back as "unknown", not as an error."""
    if isinstance(node, dict):
        out = {k: _nullable_numbers(v) for k, v in node.items()}
        if out.get("type") == "number":
            out["type"] = ["number", "null"]
        return out
    if isinstance(node, list):
        return [_nullable_numbers(v) for v in node]
    return node


def struct_schema(message_type: type[msgspec.Struct]) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of one of our message structs."""
    schema = _nullable_numbers(msgspec.json.schema(message_type))
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **schema}


@dataclass(frozen=True)
class ChannelSpec:
    topic: str
    schema_name: str
    schema: dict[str, Any]
    message_type: type[msgspec.Struct]
    description: str

    @property
    def schema_bytes(self) -> bytes:
        return json.dumps(self.schema, separators=(",", ":"), sort_keys=True).encode()


def _channel(
    topic: str,
    message_type: type[msgspec.Struct],
    description: str,
    foxglove_schema: dict[str, Any] | None = None,
) -> ChannelSpec:
    """One row of the table: our own message (its schema derived from the struct, named
    ``onboard.<Type>``) or one of Foxglove's (its published schema, under its own title)."""
    if foxglove_schema is not None:
        return ChannelSpec(
            topic, foxglove_schema["title"], foxglove_schema, message_type, description
        )
    return ChannelSpec(
        topic,
        f"onboard.{message_type.__name__}",
        struct_schema(message_type),
        message_type,
        description,
    )


class Topic:
    """The topic names, the contract of every recording: code names a topic from here,
    never as a string of its own, so a renamed or misspelt topic cannot go unnoticed."""

    REQUEST: Final = "/survey/request"
    VIEWPOINTS: Final = "/survey/viewpoints"
    PLAN: Final = "/survey/plan"
    SETPOINT: Final = "/setpoint"
    POSITION_VELOCITY: Final = "/telemetry/position_velocity_ned"
    ATTITUDE: Final = "/telemetry/attitude"
    BATTERY: Final = "/telemetry/battery"
    FLIGHT_MODE: Final = "/telemetry/flight_mode"
    TRIGGER: Final = "/camera/trigger"
    FEEDBACK: Final = "/camera/feedback"
    STATE: Final = "/state"
    STATUS: Final = "/status"
    EVENTS: Final = "/events"
    LOG: Final = "/log"
    POSE: Final = "/pose"
    LOCATION: Final = "/location"
    PATH_PLANNED: Final = "/path/planned"


_TABLE: tuple[ChannelSpec, ...] = (
    _channel(Topic.REQUEST, m.SurveyRequest, "the survey request as received"),
    _channel(Topic.VIEWPOINTS, m.ViewpointsRecord, "ordered viewpoints, NED about home"),
    _channel(Topic.PLAN, m.PlanRecord, "the trajectory flown: constant-thrust pieces"),
    _channel(
        Topic.SETPOINT, m.SetpointRecord, "every setpoint sent, with trajectory and send time"
    ),
    _channel(Topic.POSITION_VELOCITY, m.PositionVelocityNedRecord, "PX4 local NED"),
    _channel(Topic.ATTITUDE, m.AttitudeRecord, "attitude, body FRD to NED"),
    _channel(Topic.BATTERY, m.BatteryRecord, "battery charge and voltage"),
    _channel(Topic.FLIGHT_MODE, m.FlightModeRecord, "PX4 flight mode, armed, in air"),
    _channel(Topic.TRIGGER, m.TriggerRecord, "each trigger: planned/actual time, measured state"),
    _channel(Topic.FEEDBACK, m.CameraFeedback, "CAMERA_TRIGGER from the autopilot"),
    _channel(Topic.STATE, m.StateTransition, "state machine transitions with reasons"),
    _channel(Topic.STATUS, m.Status, "the status as published on Zenoh"),
    _channel(Topic.EVENTS, m.Event, "the events as published on Zenoh"),
    _channel(Topic.LOG, fg.Log, "log lines (Foxglove Log panel)", fg.LOG_SCHEMA),
    _channel(Topic.POSE, fg.PoseInFrame, "vehicle pose, ENU frame map", fg.POSE_IN_FRAME_SCHEMA),
    _channel(Topic.LOCATION, fg.LocationFix, "GNSS fix (Map panel)", fg.LOCATION_FIX_SCHEMA),
    _channel(
        Topic.PATH_PLANNED,
        fg.PosesInFrame,
        "planned path, ENU frame map (3D panel)",
        fg.POSES_IN_FRAME_SCHEMA,
    ),
)

CHANNELS: dict[str, ChannelSpec] = {spec.topic: spec for spec in _TABLE}
TOPICS: tuple[str, ...] = tuple(CHANNELS)


def channel_for(topic: str, message: msgspec.Struct) -> ChannelSpec:
    """The channel ``message`` goes on; a wrong topic or type is a bug in the caller and
    raises (every sink of the recording checks the same way)."""
    spec = CHANNELS.get(topic)
    if spec is None:
        raise KeyError(f"no channel {topic!r}; see onboard/record/channels.py")
    if not isinstance(message, spec.message_type):
        raise TypeError(f"{topic} takes {spec.message_type.__name__}, not {type(message).__name__}")
    return spec
