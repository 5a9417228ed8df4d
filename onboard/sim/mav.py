"""A typed view of the pymavlink pieces the simulated autopilot uses.

pymavlink ships no type information, so to mypy its dialect is ``Any``. The simulator
talks to it only through the Protocols and constants here, written after MAVLink's
common.xml field names, so the rest of ``onboard.sim`` is checked like any other code.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Final, Protocol

from pymavlink.dialects.v20 import common as mavlink

# MAV_RESULT (command acks)
MAV_RESULT_ACCEPTED: Final[int] = mavlink.MAV_RESULT_ACCEPTED
MAV_RESULT_TEMPORARILY_REJECTED: Final[int] = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
MAV_RESULT_DENIED: Final[int] = mavlink.MAV_RESULT_DENIED
MAV_RESULT_UNSUPPORTED: Final[int] = mavlink.MAV_RESULT_UNSUPPORTED
MAV_RESULT_FAILED: Final[int] = mavlink.MAV_RESULT_FAILED

# MAV_CMD
MAV_CMD_SET_MESSAGE_INTERVAL: Final[int] = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
MAV_CMD_REQUEST_MESSAGE: Final[int] = mavlink.MAV_CMD_REQUEST_MESSAGE
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: Final[int] = mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
MAV_CMD_COMPONENT_ARM_DISARM: Final[int] = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
MAV_CMD_DO_SET_MODE: Final[int] = mavlink.MAV_CMD_DO_SET_MODE
MAV_CMD_NAV_TAKEOFF: Final[int] = mavlink.MAV_CMD_NAV_TAKEOFF
MAV_CMD_NAV_LAND: Final[int] = mavlink.MAV_CMD_NAV_LAND
MAV_CMD_NAV_RETURN_TO_LAUNCH: Final[int] = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
MAV_CMD_DO_REPOSITION: Final[int] = mavlink.MAV_CMD_DO_REPOSITION
MAV_CMD_DO_CHANGE_SPEED: Final[int] = mavlink.MAV_CMD_DO_CHANGE_SPEED
MAV_CMD_DO_DIGICAM_CONTROL: Final[int] = mavlink.MAV_CMD_DO_DIGICAM_CONTROL
MAV_CMD_DO_TRIGGER_CONTROL: Final[int] = mavlink.MAV_CMD_DO_TRIGGER_CONTROL

# Message ids
MSG_HEARTBEAT: Final[int] = mavlink.MAVLINK_MSG_ID_HEARTBEAT
MSG_LOCAL_POSITION_NED: Final[int] = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_ODOMETRY: Final[int] = mavlink.MAVLINK_MSG_ID_ODOMETRY
MSG_ATTITUDE: Final[int] = mavlink.MAVLINK_MSG_ID_ATTITUDE
MSG_ATTITUDE_QUATERNION: Final[int] = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
MSG_GLOBAL_POSITION_INT: Final[int] = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MSG_GPS_RAW_INT: Final[int] = mavlink.MAVLINK_MSG_ID_GPS_RAW_INT
MSG_SYS_STATUS: Final[int] = mavlink.MAVLINK_MSG_ID_SYS_STATUS
MSG_EXTENDED_SYS_STATE: Final[int] = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
MSG_BATTERY_STATUS: Final[int] = mavlink.MAVLINK_MSG_ID_BATTERY_STATUS
MSG_HOME_POSITION: Final[int] = mavlink.MAVLINK_MSG_ID_HOME_POSITION
MSG_SYSTEM_TIME: Final[int] = mavlink.MAVLINK_MSG_ID_SYSTEM_TIME
MSG_AUTOPILOT_VERSION: Final[int] = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
# CURRENT_MODE, which pymavlink's bundled common dialect predates (PX4's generated
# mavlink_msg_current_mode.h: 9 bytes, CRC extra 193)
MSG_CURRENT_MODE: Final[int] = 436
CURRENT_MODE_CRC_EXTRA: Final[int] = 193

# SET_POSITION_TARGET_LOCAL_NED
POSITION_TARGET_TYPEMASK_X_IGNORE: Final[int] = mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
POSITION_TARGET_TYPEMASK_VX_IGNORE: Final[int] = mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
POSITION_TARGET_TYPEMASK_AX_IGNORE: Final[int] = mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
POSITION_TARGET_TYPEMASK_YAW_IGNORE: Final[int] = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
MAV_FRAME_LOCAL_NED: Final[int] = mavlink.MAV_FRAME_LOCAL_NED
MAV_FRAME_BODY_NED: Final[int] = mavlink.MAV_FRAME_BODY_NED
MAV_FRAME_BODY_FRD: Final[int] = mavlink.MAV_FRAME_BODY_FRD

# Telemetry enums
MAV_SEVERITY_CRITICAL: Final[int] = mavlink.MAV_SEVERITY_CRITICAL
MAV_MISSION_ACCEPTED: Final[int] = mavlink.MAV_MISSION_ACCEPTED
MAV_TYPE_QUADROTOR: Final[int] = mavlink.MAV_TYPE_QUADROTOR
MAV_AUTOPILOT_PX4: Final[int] = mavlink.MAV_AUTOPILOT_PX4
MAV_STATE_ACTIVE: Final[int] = mavlink.MAV_STATE_ACTIVE
MAV_STATE_STANDBY: Final[int] = mavlink.MAV_STATE_STANDBY
MAV_ESTIMATOR_TYPE_GPS: Final[int] = mavlink.MAV_ESTIMATOR_TYPE_GPS
GPS_FIX_TYPE_3D_FIX: Final[int] = mavlink.GPS_FIX_TYPE_3D_FIX
GPS_FIX_TYPE_NO_FIX: Final[int] = mavlink.GPS_FIX_TYPE_NO_FIX
MAV_BATTERY_FUNCTION_ALL: Final[int] = mavlink.MAV_BATTERY_FUNCTION_ALL
MAV_BATTERY_TYPE_LIPO: Final[int] = mavlink.MAV_BATTERY_TYPE_LIPO
MAV_LANDED_STATE_ON_GROUND: Final[int] = mavlink.MAV_LANDED_STATE_ON_GROUND
MAV_LANDED_STATE_TAKEOFF: Final[int] = mavlink.MAV_LANDED_STATE_TAKEOFF
MAV_LANDED_STATE_LANDING: Final[int] = mavlink.MAV_LANDED_STATE_LANDING
MAV_LANDED_STATE_IN_AIR: Final[int] = mavlink.MAV_LANDED_STATE_IN_AIR
MAV_VTOL_STATE_UNDEFINED: Final[int] = mavlink.MAV_VTOL_STATE_UNDEFINED


class Message(Protocol):
    """What every received pymavlink message offers."""

    def get_type(self) -> str: ...
    def get_srcSystem(self) -> int: ...
    def get_srcComponent(self) -> int: ...
    def get_msgbuf(self) -> bytearray: ...


class SetPositionTargetLocalNed(Message, Protocol):
    target_system: int
    coordinate_frame: int
    type_mask: int
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    afx: float
    afy: float
    afz: float
    yaw: float


class Command(Message, Protocol):
    """What COMMAND_LONG and COMMAND_INT share."""

    target_system: int
    target_component: int
    command: int
    param1: float
    param2: float
    param3: float
    param4: float


class CommandLong(Command, Protocol):
    param5: float
    param6: float
    param7: float


class CommandInt(Command, Protocol):
    x: int  # latitude, degE7
    y: int  # longitude, degE7
    z: float


class ParamRequest(Message, Protocol):
    """PARAM_REQUEST_READ and PARAM_SET (the fields the simulator reads of either)."""

    target_system: int
    param_id: str
    param_index: int
    param_value: float


class Timesync(Message, Protocol):
    tc1: int
    ts1: int


class Ping(Message, Protocol):
    target_system: int
    time_usec: int
    seq: int


class MissionRequest(Message, Protocol):
    """MISSION_REQUEST_LIST and MISSION_CLEAR_ALL."""

    target_system: int
    mission_type: int


# Field types of the ``*_send`` methods below, in MAVLink's field order (common.xml):
# N an integer field, F a float field, Fs / Ns an array of them.
N = int
F = float
Fs = Sequence[float]
Ns = Sequence[int]


class Sender(Protocol):
    """The ``*_send`` methods of pymavlink's ``MAVLink`` that the simulator calls, each
    taking its message's fields in common.xml's order (extensions left at their default)."""

    def send(self, mavmsg: object) -> None: ...

    heartbeat_send: Callable[[N, N, N, N, N], None]
    timesync_send: Callable[[N, N], None]
    ping_send: Callable[[N, N, N, N], None]
    mission_count_send: Callable[[N, N, N, N], None]
    mission_ack_send: Callable[[N, N, N, N], None]
    command_ack_send: Callable[[N, N, N, N, N, N], None]
    statustext_send: Callable[[N, bytes], None]
    param_value_send: Callable[[bytes, F, N, N, N], None]
    camera_trigger_send: Callable[[N, N], None]
    camera_image_captured_send: Callable[[N, N, N, N, N, N, N, Fs, N, N, bytes], None]
    local_position_ned_send: Callable[[N, F, F, F, F, F, F], None]
    odometry_send: Callable[[N, N, N, F, F, F, Fs, F, F, F, F, F, F, Fs, Fs, N, N, N], None]
    attitude_send: Callable[[N, F, F, F, F, F, F], None]
    attitude_quaternion_send: Callable[[N, F, F, F, F, F, F, F], None]
    global_position_int_send: Callable[[N, N, N, N, N, N, N, N, N], None]
    gps_raw_int_send: Callable[[N, N, N, N, N, N, N, N, N, N], None]
    autopilot_version_send: Callable[[N, N, N, N, N, Ns, Ns, Ns, N, N, N], None]
    sys_status_send: Callable[[N, N, N, N, N, N, N, N, N, N, N, N, N], None]
    battery_status_send: Callable[[N, N, N, N, Ns, N, N, N, N], None]
    extended_sys_state_send: Callable[[N, N], None]
    home_position_send: Callable[[N, N, N, F, F, F, Fs, F, F, F, N], None]
    system_time_send: Callable[[N, N], None]
