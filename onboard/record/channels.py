"""Every MCAP channel of a recording: topic, schema name, JSON Schema, message type.

The topic names are part of the contract (the analysis, Foxglove layouts and users' scripts
read them); the JSON Schema is written into the file with each channel, so a recording can
be validated without this code. Messages are JSON (``message_encoding`` "json", schema
encoding "jsonschema").
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import msgspec

from onboard.comms import messages as m
from onboard.record import foxglove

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


def _ours(topic: str, message_type: type[msgspec.Struct], description: str) -> ChannelSpec:
    return ChannelSpec(
        topic,
        f"onboard.{message_type.__name__}",
        struct_schema(message_type),
        message_type,
        description,
    )


def _foxglove(
    topic: str, message_type: type[msgspec.Struct], schema: dict[str, Any], description: str
) -> ChannelSpec:
    return ChannelSpec(topic, schema["title"], schema, message_type, description)


_TABLE: tuple[ChannelSpec, ...] = (
    _ours("/survey/request", m.SurveyRequest, "the survey request as received"),
    _ours("/survey/viewpoints", m.ViewpointsRecord, "ordered viewpoints, NED about home"),
    _ours("/survey/plan", m.PlanRecord, "the trajectory flown: constant-thrust pieces"),
    _ours("/setpoint", m.SetpointRecord, "every setpoint sent, with trajectory and send time"),
    _ours("/telemetry/position_velocity_ned", m.PositionVelocityNedRecord, "PX4 local NED"),
    _ours("/telemetry/attitude", m.AttitudeRecord, "attitude, body FRD to NED"),
    _ours("/telemetry/battery", m.BatteryRecord, "battery charge and voltage"),
    _ours("/telemetry/flight_mode", m.FlightModeRecord, "PX4 flight mode, armed, in air"),
    _ours("/camera/trigger", m.TriggerRecord, "each trigger: planned/actual time, measured state"),
    _ours("/camera/feedback", m.CameraFeedback, "CAMERA_TRIGGER from the autopilot"),
    _ours("/state", m.StateTransition, "state machine transitions with reasons"),
    _ours("/status", m.Status, "the status as published on Zenoh"),
    _ours("/events", m.Event, "the events as published on Zenoh"),
    _foxglove("/log", foxglove.Log, foxglove.LOG_SCHEMA, "log lines (Foxglove Log panel)"),
    _foxglove(
        "/pose", foxglove.PoseInFrame, foxglove.POSE_IN_FRAME_SCHEMA, "vehicle pose, ENU frame map"
    ),
    _foxglove(
        "/location", foxglove.LocationFix, foxglove.LOCATION_FIX_SCHEMA, "GNSS fix (Map panel)"
    ),
    _foxglove(
        "/path/planned",
        foxglove.PosesInFrame,
        foxglove.POSES_IN_FRAME_SCHEMA,
        "planned path, ENU frame map (3D panel)",
    ),
)

CHANNELS: dict[str, ChannelSpec] = {spec.topic: spec for spec in _TABLE}
TOPICS: tuple[str, ...] = tuple(CHANNELS)
