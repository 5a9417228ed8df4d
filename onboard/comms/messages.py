"""Every message type, defined once and used for Zenoh, MCAP and the CLI.

msgspec structs: decoding is validation, so a malformed request never reaches the mission
logic; ``forbid_unknown_fields`` turns a typo into a refusal instead of a silent default.
The one decoder of what a ground station sends, and its error type, is
``onboard.mission.request``.
"""

from __future__ import annotations

import secrets
import time
from typing import Literal, get_args

import msgspec

from onboard.constants import GRAVITY_NED
from onboard.survey.camera import CameraFields


class _Message(msgspec.Struct, forbid_unknown_fields=True, kw_only=True, omit_defaults=False):
    pass


# The fields are the survey room's (``CameraFields``, frozen like its ``Camera``), so the wire
# and the model state them once. The inbound rule of ``_Message`` is given as an option:
# mypy refuses a frozen struct that also derives from the unfrozen ``_Message``. (The
# docstring is the schema's description: it is part of the recording's contract.)
class CameraSpec(CameraFields, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """A camera given in full in a request, by sensor geometry or by field of view.

    Either ``sensor_width_mm``, ``sensor_height_mm`` and ``focal_length_mm``, or
    ``hfov_deg`` and ``vfov_deg``; always the image size in pixels.
    """


class RequestLimits(_Message, kw_only=True):
    """Per-mission overrides of the configured vehicle limits (never above them)."""

    u_max: float | None = None
    v_max: float | None = None


class SurveyRequest(_Message, kw_only=True):
    """What a ground station asks the drone to survey.

    The area is either WGS-84 (``area``: ``[[lat, lon], ...]`` degrees, about ``home`` or
    the vehicle's home) or local (``area_ned``: ``[[n, e], ...]`` metres about home).
    Quality is ``gsd_m`` (ground sample distance, m/px) or ``altitude_m`` (above take-off).
    """

    area: list[tuple[float, float]] | None = None
    area_ned: list[tuple[float, float]] | None = None
    holes: list[list[tuple[float, float]]] | None = None
    holes_ned: list[list[tuple[float, float]]] | None = None
    home: tuple[float, float, float] | None = None
    camera: str | CameraSpec | None = None
    shutter_s: float | None = None
    gsd_m: float | None = None
    altitude_m: float | None = None
    overlap_front: float | None = None
    overlap_side: float | None = None
    max_blur_px: float | None = None
    sweep_angle_deg: float | None = None
    limits: RequestLimits | None = None
    end_action: Literal["hold", "land", "rtl"] | None = None
    start: bool = False
    name: str | None = None


# --------------------------------------------------------------------------------------
# Everything below is added by the comms/record room. Outbound messages (replies, status,
# telemetry, records) use ``_Outbound``: a newer daemon may add fields, and an older ground
# station must still read them, so unknown fields are ignored when decoding those.
# --------------------------------------------------------------------------------------

Vec3 = tuple[float, float, float]

ErrorCode = Literal[
    "malformed",  # not UTF-8, not JSON, or not the shape of the message
    "invalid",  # well-formed but a value is out of range or inconsistent
    "too_large",  # payload above config.zenoh.max_request_bytes, or too many vertices
    "busy",  # too many queries at once; try again later
    "unknown_command",  # a command the daemon does not know
    "not_ready",  # the command does not fit the mission state (e.g. start while IDLE)
    "geofence",  # the survey leaves the configured geofence or altitude band
    "timeout",  # the daemon did not answer in its bounded handler time
    "internal",  # a bug: the handler raised; the mission state is unchanged
    "unauthorized",  # refused by access control
]
ERROR_CODES: tuple[ErrorCode, ...] = get_args(ErrorCode)


class _Outbound(msgspec.Struct, kw_only=True, omit_defaults=False):
    pass


class ErrorInfo(_Outbound, kw_only=True):
    """Why something was refused: ``field`` is the path into the request (``area[3][1]``,
    ``limits.u_max``) or None when the payload as a whole is at fault."""

    code: ErrorCode
    field: str | None = None
    message: str


class SurveyReply(_Outbound, kw_only=True, omit_defaults=True):
    """The immediate answer to a survey query; progress follows on ``status``."""

    accepted: bool
    mission_id: str | None = None
    error: ErrorInfo | None = None

    @classmethod
    def ok(cls, mission_id: str) -> SurveyReply:
        return cls(accepted=True, mission_id=mission_id)

    @classmethod
    def refused(cls, code: ErrorCode, message: str, field: str | None = None) -> SurveyReply:
        return cls(accepted=False, error=ErrorInfo(code=code, field=field, message=message))


CommandName = Literal["start", "abort", "status", "plan"]
COMMAND_NAMES: tuple[CommandName, ...] = get_args(CommandName)


class Command(_Message, kw_only=True):
    """``{"command": "start"|"abort"|"status"|"plan", "mission_id"?: ...}``.

    ``mission_id``, when given, must name the current mission, so a stale ground station
    cannot start or abort a mission it did not see.
    """

    command: CommandName
    mission_id: str | None = None


class Status(_Outbound, kw_only=True):
    """The mission as the ground station sees it; published on every change and at 1 Hz.

    ``state`` is the daemon's state machine state (IDLE, PLANNING, READY, PREFLIGHT, ARMING,
    TAKEOFF, SURVEY, FINISHING, ABORTING, REJECTED); ``viewpoint`` is the index of the next
    viewpoint to photograph (0..viewpoints), ``progress`` the fraction of the survey flown.
    ``time`` is UNIX time, seconds.
    """

    vehicle_id: str
    state: str
    mission_id: str | None = None
    progress: float = 0.0
    viewpoint: int = 0
    viewpoints: int = 0
    eta_s: float | None = None
    last_error: str | None = None
    recording: str | None = None
    message: str | None = None
    time: float


class Telemetry(_Outbound, kw_only=True):
    """What the ground station shows of the aircraft, at 5 Hz; NED about home, SI units."""

    time: float
    position_ned: Vec3 | None = None
    velocity_ned: Vec3 | None = None
    latitude_deg: float | None = None
    longitude_deg: float | None = None
    absolute_altitude_m: float | None = None
    battery_percent: float | None = None
    flight_mode: str | None = None
    armed: bool | None = None
    in_air: bool | None = None


EventKind = Literal["trigger", "transition", "warning", "error", "info"]


class Event(_Outbound, kw_only=True):
    """Something that happened once: a camera trigger, a state transition, a warning."""

    time: float
    kind: EventKind
    message: str
    mission_id: str | None = None
    data: dict[str, str | float | int | bool | None] | None = None


class PlanPiece(_Outbound, kw_only=True):
    """One constant-thrust piece: duration ``dt`` (s) and specific thrust without gravity."""

    dt: float
    thrust: Vec3


class PassagePredictionRecord(_Outbound, kw_only=True):
    """A viewpoint's passage as predicted before flight (onboard/prediction.py)."""

    speed_m_s: float
    along_m: float
    across_m: float
    distance_m: float
    time_s: float
    fired_by: str
    v_blur_bound: float | None = None
    leg_speed_bound_m_s: float | None = None


class PlanPredictionRecord(_Outbound, kw_only=True):
    """What PX4 was predicted to fly: the plan through PX4's loops and the airframe."""

    model: str
    replans: int
    blur_ok: bool
    horizontal_speed_cap_m_s: float | None = None
    v_blur: float | None = None
    target_speed_m_s: float | None = None
    tracking_error_rms_m: float
    tracking_error_max_m: float
    viewpoints: list[PassagePredictionRecord]


class PlanRecord(_Outbound, kw_only=True):
    """A trajectory as flown: pieces from the start state (the knots follow from them).

    Waypoint ``i`` is reached at the end of piece ``waypoint_piece_index[i]``. ``drag_per_s``
    is the airframe drag the pieces integrate (0 in plans recorded before it existed).
    """

    mission_id: str | None = None
    start_position: Vec3
    start_velocity: Vec3
    gravity: Vec3 = GRAVITY_NED
    pieces: list[PlanPiece]
    waypoint_piece_index: list[int]
    waypoint_times: list[float] = []
    duration_s: float
    method: str | None = None
    solve_time_s: float | None = None
    u_max: float | None = None
    v_max: float | None = None
    v_blur: float | None = None
    notes: list[str] = []
    drag_per_s: float = 0.0
    prediction: PlanPredictionRecord | None = None


class CommandReply(_Outbound, kw_only=True, omit_defaults=True):
    """The answer to a command: ``ok`` or an error; ``status`` and ``plan`` for those
    commands (``plan`` is None before anything is planned)."""

    ok: bool
    command: str
    mission_id: str | None = None
    error: ErrorInfo | None = None
    status: Status | None = None
    plan: PlanRecord | None = None

    @classmethod
    def refused(
        cls, command: str, code: ErrorCode, message: str, field: str | None = None
    ) -> CommandReply:
        return cls(
            ok=False, command=command, error=ErrorInfo(code=code, field=field, message=message)
        )


# ---- records (MCAP channels; see onboard/record/channels.py for the topic table) -------


class ViewpointRecord(_Outbound, kw_only=True):
    index: int
    position_ned: Vec3
    max_speed: float | None = None


class ViewpointsRecord(_Outbound, kw_only=True):
    """The ordered viewpoints the survey room made of the area (NED about home)."""

    mission_id: str | None = None
    viewpoints: list[ViewpointRecord]
    altitude_m: float | None = None
    gsd_m: float | None = None
    v_blur: float | None = None
    camera: str | None = None
    home_lat_deg: float | None = None
    home_lon_deg: float | None = None
    home_alt_m: float | None = None


class SetpointRecord(_Outbound, kw_only=True):
    """Every setpoint sent: ``t`` on the trajectory (s), NED position/velocity and the
    kinematic acceleration u + g; ``send_time`` UNIX s; ``late_s`` behind its deadline;
    ``send_monotonic_s`` the daemon's monotonic clock at the send (s, arbitrary origin),
    which a step of the wall clock (NTP, GPS time) does not move. Recordings from before
    it read it as absent (null)."""

    t: float
    position_ned: Vec3
    velocity_ned: Vec3
    acceleration_ned: Vec3
    send_time: float
    late_s: float | None = None
    send_monotonic_s: float | None = None


class PositionVelocityNedRecord(_Outbound, kw_only=True):
    """The autopilot's position and velocity estimate, PX4's local NED about home (m, m/s);
    ``time`` the daemon's UNIX time (s) as it came."""

    time: float
    position_ned: Vec3
    velocity_ned: Vec3


class AttitudeRecord(_Outbound, kw_only=True):
    """Body FRD to local NED; quaternion (w, x, y, z), Euler angles in degrees."""

    time: float
    quaternion_wxyz: tuple[float, float, float, float] | None = None
    roll_deg: float | None = None
    pitch_deg: float | None = None
    yaw_deg: float | None = None


class BatteryRecord(_Outbound, kw_only=True):
    time: float
    remaining_percent: float | None = None
    voltage_v: float | None = None


class FlightModeRecord(_Outbound, kw_only=True):
    time: float
    flight_mode: str
    armed: bool | None = None
    in_air: bool | None = None


class TriggerRecord(_Outbound, kw_only=True):
    """A camera trigger at viewpoint ``viewpoint``: planned and actual trajectory time (s),
    the measured position and speed at the exposure, and UNIX send time.

    ``fired_by`` says how: ``crossing`` (the vehicle crossed the plane through the viewpoint
    perpendicular to the planned velocity), ``closest_approach`` (a stop), ``planned_time``
    (the fallback: planned time + ``lag_s``) or ``missed`` (never fired; ``ok`` false and
    ``error`` gives the reason). ``along_m``/``across_m``: the exposure position from the
    viewpoint along the planned velocity (> 0 past it) and horizontally across (> 0 right).
    Recordings from before these fields read them as absent (null)."""

    viewpoint: int
    planned_time: float
    actual_time: float
    send_time: float
    position_ned: Vec3 | None = None
    velocity_ned: Vec3 | None = None
    speed: float | None = None
    planned_position_ned: Vec3 | None = None
    backend: str | None = None
    ok: bool = True
    error: str | None = None
    fired_by: str | None = None
    exposure_time: float | None = None
    planned_velocity_ned: Vec3 | None = None
    along_m: float | None = None
    across_m: float | None = None
    lag_s: float | None = None


class CameraFeedback(_Outbound, kw_only=True):
    """CAMERA_TRIGGER from the autopilot: its sequence number and its own time stamp."""

    time: float
    seq: int
    time_usec: int | None = None
    viewpoint: int | None = None


class StateTransition(_Outbound, kw_only=True):
    time: float
    from_state: str
    to_state: str
    reason: str
    mission_id: str | None = None


def new_mission_id(now: float | None = None) -> str:
    """Sortable, unique, and safe as a file name and a Zenoh key segment."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(time.time() if now is None else now))
    return f"{stamp}-{secrets.token_hex(3)}"


def encode(message: msgspec.Struct) -> bytes:
    return msgspec.json.encode(message)
