"""Foxglove's well-known message types, so a recording opens usefully in Foxglove.

Schema names and fields are exactly those Foxglove publishes (foxglove/schemas,
``schemas/jsonschema``): ``foxglove.Log``, ``foxglove.PoseInFrame``, ``foxglove.LocationFix``,
``foxglove.PosesInFrame``. Foxglove's 3D panel draws z up, so poses and paths are written in
the frame ``map`` = ENU about home (x east, y north, z up, REP-103); everything else in the
recording stays PX4 local NED.

JSON has no NaN and msgspec writes NaN as ``null``, which Foxglove's schemas do not allow:
the helpers return None for a non-finite input, and the caller skips that message.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import msgspec

from onboard import rotation

FRAME = "map"


class Time(msgspec.Struct, kw_only=True):
    sec: int
    nsec: int

    @classmethod
    def from_ns(cls, ns: int) -> Time:
        return cls(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


class Vector3(msgspec.Struct, kw_only=True):
    x: float
    y: float
    z: float


class Quaternion(msgspec.Struct, kw_only=True):
    x: float
    y: float
    z: float
    w: float


class Pose(msgspec.Struct, kw_only=True):
    position: Vector3
    orientation: Quaternion


class Log(msgspec.Struct, kw_only=True):
    """foxglove.Log; ``level``: 0 UNKNOWN, 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL."""

    timestamp: Time
    level: int
    message: str
    name: str
    file: str
    line: int


class _InFrame(msgspec.Struct, kw_only=True):
    """What Foxglove's located messages begin with: when, and in which frame."""

    timestamp: Time
    frame_id: str


class PoseInFrame(_InFrame, kw_only=True):
    pose: Pose


class PosesInFrame(_InFrame, kw_only=True):
    poses: list[Pose]


class LocationFix(_InFrame, kw_only=True):
    """foxglove.LocationFix; ``position_covariance_type`` 0 UNKNOWN .. 3 KNOWN."""

    latitude: float
    longitude: float
    altitude: float
    position_covariance: tuple[float, float, float, float, float, float, float, float, float]
    position_covariance_type: int


LOG_LEVELS = {"unknown": 0, "debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}

# ---- JSON Schemas, as Foxglove publishes them -------------------------------------------

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}


def _xyz(title: str, keys: str) -> dict[str, Any]:
    return {
        "title": title,
        "type": "object",
        "properties": {k: {"type": "number"} for k in keys},
    }


_POSE = {
    "title": "foxglove.Pose",
    "type": "object",
    "properties": {
        "position": _xyz("foxglove.Vector3", "xyz"),
        "orientation": _xyz("foxglove.Quaternion", "xyzw"),
    },
}


def _enum(title: str, names: Sequence[str]) -> dict[str, Any]:
    return {"title": title, "oneOf": [{"title": n, "const": i} for i, n in enumerate(names)]}


LOG_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of log message"},
        "level": _enum(
            "foxglove.LogLevel", ["UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"]
        ),
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
}

POSE_IN_FRAME_SCHEMA: dict[str, Any] = {
    "title": "foxglove.PoseInFrame",
    "description": "A timestamped pose for an object or reference frame in 3D space",
    "type": "object",
    "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE},
}

POSES_IN_FRAME_SCHEMA: dict[str, Any] = {
    "title": "foxglove.PosesInFrame",
    "description": "An array of timestamped poses for an object or reference frame in 3D space",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "poses": {"type": "array", "items": _POSE},
    },
}

LOCATION_FIX_SCHEMA: dict[str, Any] = {
    "title": "foxglove.LocationFix",
    "description": "A navigation satellite fix for any Global Navigation Satellite System",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "latitude": {"type": "number"},
        "longitude": {"type": "number"},
        "altitude": {"type": "number"},
        "position_covariance": {
            "type": "array",
            "items": {"type": "number"},
            "minItems": 9,
            "maxItems": 9,
        },
        "position_covariance_type": _enum(
            "foxglove.PositionCovarianceType",
            ["UNKNOWN", "APPROXIMATED", "DIAGONAL_KNOWN", "KNOWN"],
        ),
    },
}

# ---- NED (PX4) -> ENU (Foxglove) ----------------------------------------------------------

_H = math.sqrt(0.5)
_Q_ENU_NED = (0.0, _H, _H, 0.0)  # swaps north/east, flips down to up
_Q_FRD_FLU = (0.0, 1.0, 0.0, 0.0)  # body forward-right-down -> forward-left-up


def quaternion_enu_flu(q_ned_frd_wxyz: Sequence[float]) -> Quaternion:
    """PX4's attitude (body FRD -> NED, w x y z) as the ROS/Foxglove one (FLU -> ENU)."""
    q = (q_ned_frd_wxyz[0], q_ned_frd_wxyz[1], q_ned_frd_wxyz[2], q_ned_frd_wxyz[3])
    w, x, y, z = rotation.mul(rotation.mul(_Q_ENU_NED, q), _Q_FRD_FLU)
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    return Quaternion(x=x, y=y, z=z, w=w)


def quaternion_from_euler_deg(
    roll_deg: float, pitch_deg: float, yaw_deg: float
) -> tuple[float, float, float, float]:
    """PX4's Euler angles (yaw, then pitch, then roll: intrinsic Z-Y-X, body FRD -> NED)
    as the same attitude quaternion, w x y z: what MAVSDK's ``attitude_euler`` reports
    back in the form ``quaternion_enu_flu`` takes."""
    return rotation.from_euler(
        math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg)
    )


def enu(position_ned: Sequence[float]) -> Vector3:
    n, e, d = position_ned
    return Vector3(x=e, y=n, z=-d)


def _finite(values: Iterable[float]) -> bool:
    return all(math.isfinite(v) for v in values)


_LEVEL = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def pose(
    time_ns: int,
    position_ned: Sequence[float],
    attitude_wxyz: Sequence[float] | None = None,
) -> PoseInFrame | None:
    """The vehicle's pose for ``/pose``; None if the position is not finite."""
    if not _finite(position_ned):
        return None
    orientation = (
        quaternion_enu_flu(attitude_wxyz)
        if attitude_wxyz is not None and _finite(attitude_wxyz)
        else _LEVEL
    )
    return PoseInFrame(
        timestamp=Time.from_ns(time_ns),
        frame_id=FRAME,
        pose=Pose(position=enu(position_ned), orientation=orientation),
    )


def planned_path(time_ns: int, positions_ned: Iterable[Sequence[float]]) -> PosesInFrame:
    """A planned path (sampled trajectory or viewpoints) for ``/path/planned``."""
    poses = [Pose(position=enu(p), orientation=_LEVEL) for p in positions_ned if _finite(p)]
    return PosesInFrame(timestamp=Time.from_ns(time_ns), frame_id=FRAME, poses=poses)


def location(
    time_ns: int, latitude_deg: float, longitude_deg: float, altitude_m: float
) -> LocationFix | None:
    """A GNSS fix for ``/location`` (Foxglove's Map panel); None without a finite fix."""
    if not _finite((latitude_deg, longitude_deg, altitude_m)):
        return None
    return LocationFix(
        timestamp=Time.from_ns(time_ns),
        frame_id="gps",
        latitude=latitude_deg,
        longitude=longitude_deg,
        altitude=altitude_m,
        position_covariance=(0.0,) * 9,
        position_covariance_type=0,
    )


def log(
    time_ns: int, level: str, message: str, name: str = "onboard", file: str = "", line: int = 0
) -> Log:
    """A log line for ``/log``; ``level`` one of debug, info, warning, error, fatal."""
    return Log(
        timestamp=Time.from_ns(time_ns),
        level=LOG_LEVELS.get(level.lower(), 0),
        message=message,
        name=name,
        file=file,
        line=max(0, line),
    )
