"""The one way a ground station's request comes in: decode, check, resolve, or refuse.

The daemon, ``onboard grid`` and ``onboard submit`` all go through here, so a request the
air would refuse is refused on the ground with the same code, field and message. Every
refusal is a ``RequestError``: what the reply needs (``ErrorInfo``: code, field path,
message). The survey room refuses with its own ``SurveyError`` (it imports no other room);
``task_for_request`` is the one place that turns it into a ``RequestError``.

Order matters for a hostile request: size first (bytes, then vertex counts), so a
10^6-vertex ring is refused in microseconds; then the fields that need no map; then what
needs the configuration, the camera library and the home point.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import TypeVar

import msgspec

from onboard.comms.messages import (
    COMMAND_NAMES,
    CameraSpec,
    Command,
    CommandName,
    ErrorCode,
    ErrorInfo,
    SurveyRequest,
)
from onboard.config import Config
from onboard.decoding import RepeatedKey, field_problem, join_path, unique_object
from onboard.survey.camera import Camera
from onboard.survey.errors import GeofenceError, SurveyError
from onboard.tasking import SurveyTask, resolve_task

T = TypeVar("T")

MAX_REQUEST_BYTES = 1_048_576
"""The default of ``config.zenoh.max_request_bytes``; the daemon passes the configured one."""
MAX_COMMAND_BYTES = 65_536
MAX_POLYGON_VERTICES = 10_000
"""A survey area is a field boundary, not a point cloud: 10 000 vertices is far above any
real boundary and keeps a hostile request from costing the planner minutes."""
MAX_MISSION_ID_CHARS = 128
MAX_NAME_CHARS = 200


class RequestError(ValueError):
    """A request (or command) the daemon refuses; carries what the reply needs."""

    def __init__(self, code: ErrorCode, field: str | None, message: str) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.code: ErrorCode = code
        self.field = field
        self.message = message

    def info(self) -> ErrorInfo:
        return ErrorInfo(code=self.code, field=self.field, message=self.message)


# ---- bytes -> a struct --------------------------------------------------------------


def _from_validation_error(error: msgspec.ValidationError) -> RequestError:
    problem = field_problem(error)
    if problem.kind == "unknown_field":
        return RequestError("malformed", problem.field, "unknown field")
    if problem.kind == "missing_field":
        return RequestError("malformed", problem.field, "required field missing")
    if problem.kind == "out_of_range":
        return RequestError("invalid", problem.at or None, "number out of range")
    return RequestError("malformed", problem.at or None, problem.message)


def decode_json(payload: bytes | bytearray | memoryview | str, max_bytes: int, type_: type[T]) -> T:
    """A bounded, UTF-8, JSON payload as ``type_``, or the ``RequestError`` saying why not."""
    data = payload.encode() if isinstance(payload, str) else bytes(payload)
    if len(data) > max_bytes:
        raise RequestError(
            "too_large", None, f"payload is {len(data)} bytes; at most {max_bytes} accepted"
        )
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise RequestError("malformed", None, f"not UTF-8 (byte {error.start})") from None
    try:
        return msgspec.json.decode(data, type=type_)
    except msgspec.ValidationError as error:
        raise _from_validation_error(error) from None
    except msgspec.DecodeError as error:
        raise RequestError("malformed", None, f"not JSON: {error}") from None


# ---- the fields that need no map ----------------------------------------------------


def _require(ok: bool, field: str, message: str, code: ErrorCode = "invalid") -> None:
    if not ok:
        raise RequestError(code, field, message)


def _check_finite(value: object, path: str) -> None:
    """JSON has no NaN, but an overflowing literal or a non-JSON producer can smuggle one
    in; a NaN limit or vertex would poison every comparison downstream."""
    if isinstance(value, float):
        if not math.isfinite(value):
            raise RequestError("invalid", path or None, "must be a finite number")
    elif isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            _check_finite(item, f"{path}[{i}]")
    elif isinstance(value, msgspec.Struct):
        for name in value.__struct_fields__:
            _check_finite(getattr(value, name), join_path(path, name))


def _check_sizes(request: SurveyRequest) -> None:
    """Vertex counts first: every later check walks the vertices in Python, and a hostile
    10^6-vertex ring must be refused in microseconds, not after a second of scanning."""
    for key in ("area", "area_ned"):
        points = getattr(request, key)
        if points is not None:
            _require(
                len(points) <= MAX_POLYGON_VERTICES,
                key,
                f"{len(points)} vertices; at most {MAX_POLYGON_VERTICES} accepted",
                "too_large",
            )
    for key in ("holes", "holes_ned"):
        holes = getattr(request, key)
        if holes is not None:
            total = sum(len(hole) for hole in holes)
            _require(
                len(holes) <= MAX_POLYGON_VERTICES and total <= MAX_POLYGON_VERTICES,
                key,
                f"{len(holes)} holes, {total} vertices in all; at most "
                f"{MAX_POLYGON_VERTICES} accepted",
                "too_large",
            )


def _check_latlon(lat: float, lon: float, field: str) -> None:
    _require(-90.0 <= lat <= 90.0, f"{field}[0]", "latitude must be in [-90, 90] deg")
    _require(-180.0 <= lon <= 180.0, f"{field}[1]", "longitude must be in [-180, 180] deg")


def _check_polygon(points: list[tuple[float, float]], field: str, *, wgs84: bool) -> None:
    """At least a triangle, and (WGS-84) every vertex on the globe; the counts are capped
    by ``_check_sizes`` already."""
    _require(len(points) >= 3, field, "a polygon needs at least 3 vertices")
    if wgs84:
        for i, (lat, lon) in enumerate(points):
            _check_latlon(lat, lon, f"{field}[{i}]")


def _check_area(request: SurveyRequest) -> None:
    _require(
        (request.area is None) != (request.area_ned is None),
        "area",
        "give exactly one of area (WGS-84 [[lat, lon], ...]) or area_ned ([[n, e], ...] m)",
    )
    if request.area is not None:
        _check_polygon(request.area, "area", wgs84=True)
        _require(request.holes_ned is None, "holes_ned", "holes_ned goes with area_ned; use holes")
    if request.area_ned is not None:
        _check_polygon(request.area_ned, "area_ned", wgs84=False)
        _require(request.holes is None, "holes", "holes goes with area; use holes_ned")
    for key in ("holes", "holes_ned"):
        for i, hole in enumerate(getattr(request, key) or ()):
            _check_polygon(hole, f"{key}[{i}]", wgs84=key == "holes")
    if request.home is not None:
        lat, lon, _alt = request.home
        _check_latlon(lat, lon, "home")


def _check_camera(camera: CameraSpec, field: str) -> None:
    _require(camera.image_width_px > 0, f"{field}.image_width_px", "must be > 0 px")
    _require(camera.image_height_px > 0, f"{field}.image_height_px", "must be > 0 px")
    geometry = (camera.sensor_width_mm, camera.sensor_height_mm, camera.focal_length_mm)
    fov = (camera.hfov_deg, camera.vfov_deg)
    _require(
        all(v is not None for v in geometry) or all(v is not None for v in fov),
        field,
        "give sensor_width_mm, sensor_height_mm and focal_length_mm, or hfov_deg and vfov_deg",
    )
    for key in ("sensor_width_mm", "sensor_height_mm", "focal_length_mm", "shutter_s"):
        value = getattr(camera, key)
        _require(value is None or value > 0.0, f"{field}.{key}", "must be > 0")
    for key in ("hfov_deg", "vfov_deg"):
        value = getattr(camera, key)
        _require(value is None or 0.0 < value < 180.0, f"{field}.{key}", "must be in (0, 180) deg")


def _check_quality(request: SurveyRequest) -> None:
    _require(
        (request.gsd_m is None) != (request.altitude_m is None),
        "gsd_m",
        "give exactly one of gsd_m (m/px) or altitude_m (m above take-off)",
    )
    _require(request.gsd_m is None or request.gsd_m > 0.0, "gsd_m", "must be > 0 m/px")
    _require(request.altitude_m is None or request.altitude_m > 0.0, "altitude_m", "must be > 0 m")
    for key in ("overlap_front", "overlap_side"):
        value = getattr(request, key)
        _require(value is None or 0.0 <= value <= 0.95, key, "must be in [0, 0.95]")
    _require(
        request.max_blur_px is None or request.max_blur_px > 0.0, "max_blur_px", "must be > 0 px"
    )
    _require(request.shutter_s is None or request.shutter_s > 0.0, "shutter_s", "must be > 0 s")


def check_request(request: SurveyRequest) -> None:
    """Field checks that need no map: sizes, ranges, one-of choices. ``task_for_request``
    runs them first, so a request built in code is held to the same rules as one decoded."""
    _check_sizes(request)
    _check_finite(request, "")
    _check_area(request)
    _check_quality(request)
    if isinstance(request.camera, str):
        _require(bool(request.camera.strip()), "camera", "must name a camera")
    elif isinstance(request.camera, CameraSpec):
        _check_camera(request.camera, "camera")
    if request.limits is not None:
        for key in ("u_max", "v_max"):
            value = getattr(request.limits, key)
            _require(value is None or value > 0.0, f"limits.{key}", "must be > 0")
    if request.name is not None:
        _require(
            len(request.name) <= MAX_NAME_CHARS, "name", f"at most {MAX_NAME_CHARS} characters"
        )


def decode_request(
    payload: bytes | bytearray | memoryview | str, max_bytes: int = MAX_REQUEST_BYTES
) -> SurveyRequest:
    """A survey query's payload as a checked SurveyRequest, or RequestError naming the field."""
    request = decode_json(payload, max_bytes, SurveyRequest)
    check_request(request)
    _check_unique_keys(payload)  # after check_request: the vertex caps bound what it reads
    return request


def _check_unique_keys(payload: bytes | bytearray | memoryview | str) -> None:
    """Every object's keys once: msgspec, like every JSON decoder, keeps the last of a
    repeated key, so ``"altitude_m": 10, "altitude_m": 100`` flew at 100 m without a word."""
    text = payload if isinstance(payload, str) else bytes(payload)
    try:
        json.loads(text, object_pairs_hook=unique_object)
    except RepeatedKey as repeated:
        raise RequestError("malformed", repeated.field or None, repeated.message) from None
    except (ValueError, RecursionError):  # msgspec decoded it: its word on the syntax stands
        return


# ---- what needs the map: configuration, camera library, home ------------------------


def task_for_request(
    request: SurveyRequest,
    config: Config,
    cameras: Mapping[str, Camera],
    home_lla: tuple[float, float, float] | None = None,
) -> SurveyTask:
    """Check and resolve a whole request; nothing is returned unless all of it is valid.

    ``home_lla`` is the vehicle's home (the origin of PX4's local NED frame) when known; a
    WGS-84 area is converted about it, else about ``request.home``. A refusal of the survey
    room is ``invalid``, or ``geofence`` when the survey would leave the configured fence.
    """
    check_request(request)
    try:
        return resolve_task(request, config, cameras, home_lla)
    except GeofenceError as error:
        raise RequestError("geofence", error.field, error.message) from None
    except SurveyError as error:
        raise RequestError("invalid", error.field, error.message) from None


def admit_request(
    payload: bytes | bytearray | memoryview | str,
    config: Config,
    cameras: Mapping[str, Camera],
    home_lla: tuple[float, float, float] | None = None,
) -> tuple[SurveyRequest, SurveyTask]:
    """A survey query's payload -> the request and its task, with the daemon's limits
    (``config.zenoh.max_request_bytes``); what the daemon and ``onboard grid`` both run."""
    request = decode_request(payload, config.zenoh.max_request_bytes)
    return request, task_for_request(request, config, cameras, home_lla)


# ---- commands -----------------------------------------------------------------------


class _AnyCommand(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    command: str
    mission_id: str | None = None


def _command_name(name: str) -> CommandName:
    for known in COMMAND_NAMES:
        if name == known:
            return known
    raise RequestError(
        "unknown_command",
        "command",
        f"unknown command {name[:40]!r}; one of {', '.join(COMMAND_NAMES)}",
    )


def decode_command(
    payload: bytes | bytearray | memoryview, max_bytes: int = MAX_COMMAND_BYTES
) -> Command:
    """A command query's payload; an unknown command name gets its own code."""
    raw = decode_json(payload, max_bytes, _AnyCommand)
    _check_unique_keys(payload)  # {"command": "status", "command": "abort"} aborted
    name = _command_name(raw.command)
    if raw.mission_id is not None and len(raw.mission_id) > MAX_MISSION_ID_CHARS:
        # Mission ids are ~23 characters; a longer one is never current, and refusing it here
        # keeps a hostile string out of the replies and logs that would echo it.
        raise RequestError("invalid", "mission_id", f"at most {MAX_MISSION_ID_CHARS} characters")
    return Command(command=name, mission_id=raw.mission_id)
