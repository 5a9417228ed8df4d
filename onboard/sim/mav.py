"""A typed view of the pymavlink pieces the simulated autopilot uses.

pymavlink ships no type information, so to mypy its dialect is ``Any``. The simulator
talks to it only through the Protocols and constants here, written after MAVLink's
common.xml field names, so the rest of ``onboard.sim`` is checked like any other code.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final, Protocol

from pymavlink.dialects.v20 import common as mavlink

# MAV_RESULT (command acks)
MAV_RESULT_ACCEPTED: Final[int] = mavlink.MAV_RESULT_ACCEPTED
MAV_RESULT_TEMPORARILY_REJECTED: Final[int] = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
MAV_RESULT_DENIED: Final[int] = mavlink.MAV_RESULT_DENIED
MAV_RESULT_UNSUPPORTED: Final[int] = mavlink.MAV_RESULT_UNSUPPORTED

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


class CommandLong(Message, Protocol):
    target_system: int
    target_component: int
    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    param5: float
    param6: float
    param7: float


class CommandInt(Message, Protocol):
    target_system: int
    target_component: int
    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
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


class Sender(Protocol):
    """The ``*_send`` methods of ``pymavlink``'s ``MAVLink`` the simulator calls."""

    def send(self, mavmsg: object) -> None: ...
    def heartbeat_send(
        self, type: int, autopilot: int, base_mode: int, custom_mode: int, system_status: int
    ) -> None: ...
    def timesync_send(self, tc1: int, ts1: int) -> None: ...
    def ping_send(
        self, time_usec: int, seq: int, target_system: int, target_component: int
    ) -> None: ...
    def mission_count_send(
        self, target_system: int, target_component: int, count: int, mission_type: int
    ) -> None: ...
    def mission_ack_send(
        self, target_system: int, target_component: int, type: int, mission_type: int
    ) -> None: ...
    def command_ack_send(
        self,
        command: int,
        result: int,
        progress: int,
        result_param2: int,
        target_system: int,
        target_component: int,
    ) -> None: ...
    def statustext_send(self, severity: int, text: bytes) -> None: ...
    def param_value_send(
        self,
        param_id: bytes,
        param_value: float,
        param_type: int,
        param_count: int,
        param_index: int,
    ) -> None: ...
    def camera_trigger_send(self, time_usec: int, seq: int) -> None: ...
    def camera_image_captured_send(
        self,
        time_boot_ms: int,
        time_utc: int,
        camera_id: int,
        lat: int,
        lon: int,
        alt: int,
        relative_alt: int,
        q: Sequence[float],
        image_index: int,
        capture_result: int,
        file_url: bytes,
    ) -> None: ...
    def local_position_ned_send(
        self, time_boot_ms: int, x: float, y: float, z: float, vx: float, vy: float, vz: float
    ) -> None: ...
    def odometry_send(
        self,
        time_usec: int,
        frame_id: int,
        child_frame_id: int,
        x: float,
        y: float,
        z: float,
        q: Sequence[float],
        vx: float,
        vy: float,
        vz: float,
        rollspeed: float,
        pitchspeed: float,
        yawspeed: float,
        pose_covariance: Sequence[float],
        velocity_covariance: Sequence[float],
        reset_counter: int,
        estimator_type: int,
        quality: int,
    ) -> None: ...
    def attitude_send(
        self,
        time_boot_ms: int,
        roll: float,
        pitch: float,
        yaw: float,
        rollspeed: float,
        pitchspeed: float,
        yawspeed: float,
    ) -> None: ...
    def attitude_quaternion_send(
        self,
        time_boot_ms: int,
        q1: float,
        q2: float,
        q3: float,
        q4: float,
        rollspeed: float,
        pitchspeed: float,
        yawspeed: float,
    ) -> None: ...
    def global_position_int_send(
        self,
        time_boot_ms: int,
        lat: int,
        lon: int,
        alt: int,
        relative_alt: int,
        vx: int,
        vy: int,
        vz: int,
        hdg: int,
    ) -> None: ...
    def gps_raw_int_send(
        self,
        time_usec: int,
        fix_type: int,
        lat: int,
        lon: int,
        alt: int,
        eph: int,
        epv: int,
        vel: int,
        cog: int,
        satellites_visible: int,
    ) -> None: ...
    def autopilot_version_send(
        self,
        capabilities: int,
        flight_sw_version: int,
        middleware_sw_version: int,
        os_sw_version: int,
        board_version: int,
        flight_custom_version: Sequence[int],
        middleware_custom_version: Sequence[int],
        os_custom_version: Sequence[int],
        vendor_id: int,
        product_id: int,
        uid: int,
    ) -> None: ...
    def sys_status_send(
        self,
        onboard_control_sensors_present: int,
        onboard_control_sensors_enabled: int,
        onboard_control_sensors_health: int,
        load: int,
        voltage_battery: int,
        current_battery: int,
        battery_remaining: int,
        drop_rate_comm: int,
        errors_comm: int,
        errors_count1: int,
        errors_count2: int,
        errors_count3: int,
        errors_count4: int,
    ) -> None: ...
    def battery_status_send(
        self,
        id: int,
        battery_function: int,
        type: int,
        temperature: int,
        voltages: Sequence[int],
        current_battery: int,
        current_consumed: int,
        energy_consumed: int,
        battery_remaining: int,
    ) -> None: ...
    def extended_sys_state_send(self, vtol_state: int, landed_state: int) -> None: ...
    def home_position_send(
        self,
        latitude: int,
        longitude: int,
        altitude: int,
        x: float,
        y: float,
        z: float,
        q: Sequence[float],
        approach_x: float,
        approach_y: float,
        approach_z: float,
        time_usec: int,
    ) -> None: ...
    def system_time_send(self, time_unix_usec: int, time_boot_ms: int) -> None: ...
