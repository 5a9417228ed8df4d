"""What the simulated autopilot sends on its own: PX4 SITL's telemetry stream (message
by message, on PX4's default intervals, changeable with SET_MESSAGE_INTERVAL) and its
EVENT messages.

The flight logic changes state; this only reports it, reading the ``SimContext`` under
the autopilot's lock (the caller's).
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from onboard.rotation import conj, rotate
from onboard.sim import mav
from onboard.sim import modes as px4modes
from onboard.sim.context import SimContext
from onboard.sim.events import EVENT_CRC_EXTRA, EVENT_MSG_ID, Event, event_payload

# PX4's AUTOPILOT_VERSION capabilities (v1.16 SITL), PARAM_ENCODE_BYTEWISE included.
PX4_CAPABILITIES = 0xE8FF
PX4_VERSION = (1, 16, 0)
FIRMWARE_VERSION_TYPE_OFFICIAL = 255

# Default telemetry intervals (s) of PX4 SITL's onboard link as measured.
DEFAULT_INTERVALS: dict[int, float] = {
    mav.MSG_HEARTBEAT: 1.0,
    mav.MSG_LOCAL_POSITION_NED: 1.0 / 30.0,
    mav.MSG_ODOMETRY: 1.0 / 30.0,
    mav.MSG_ATTITUDE: 1.0 / 90.0,
    mav.MSG_ATTITUDE_QUATERNION: 1.0 / 10.0,
    mav.MSG_GLOBAL_POSITION_INT: 1.0 / 33.0,
    mav.MSG_GPS_RAW_INT: 1.0 / 5.0,
    mav.MSG_SYS_STATUS: 1.0 / 5.0,
    mav.MSG_EXTENDED_SYS_STATE: 1.0 / 1.2,
    mav.MSG_BATTERY_STATUS: 2.0,
    mav.MSG_HOME_POSITION: 2.0,
    mav.MSG_SYSTEM_TIME: 1.0,
    mav.MSG_CURRENT_MODE: 2.0,
}
# Commander publishes vehicle_status on every change and at least this often; CURRENT_MODE
# goes out at its interval only if vehicle_status was published since the last one
# (streams/CURRENT_MODE.hpp), so a short interval sends it on a mode change and at 2 Hz.
STATUS_PERIOD_S = 0.5
# MAV_STANDARD_MODE of PX4's modes (lib/modes/standard_modes.hpp, a multicopter)
_STANDARD_MODES: dict[str, int] = {
    "POSCTL": 1,
    "ALTCTL": 4,
    "RTL": 5,
    "MISSION": 6,
    "LAND": 7,
    "TAKEOFF": 8,
}

# onboard_control_sensors_* bits PX4 SITL reports.
_SENSORS_ALWAYS: int = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
)
_SENSOR_GPS: int = mavlink.MAV_SYS_STATUS_SENSOR_GPS
_SENSOR_BATTERY: int = mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
_SENSOR_RC: int = mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
_PREARM: int = mavlink.MAV_SYS_STATUS_PREARM_CHECK


class _RawMessage(mavlink.MAVLink_message):  # type: ignore[misc]  # pymavlink ships no types: its base is Any
    """A MAVLink 2 message that pymavlink's bundled common dialect predates (EVENT,
    CURRENT_MODE), from its id, name, CRC extra and packed payload."""

    def __init__(self, msg_id: int, name: str, crc_extra: int, payload: bytes) -> None:
        mavlink.MAVLink_message.__init__(self, msg_id, name)
        self.id, self.msgname, self.crc_extra = msg_id, name, crc_extra
        self._fieldnames: list[str] = []
        self._payload_bytes = payload

    def pack(self, mav: object, force_mavlink1: bool = False) -> bytes:
        packed: bytes = self._pack(mav, self.crc_extra, self._payload_bytes, force_mavlink1=False)
        return packed


# ---------------------------------------------------------------------- position


def send_local_position(ctx: SimContext) -> None:
    if not ctx.local_ok():
        return
    p, v = ctx.vehicle.position, ctx.vehicle.velocity
    ctx.tx.local_position_ned_send(ctx.boot_ms(), p[0], p[1], p[2], v[0], v[1], v[2])


def send_odometry(ctx: SimContext) -> None:
    if not ctx.local_ok():
        return
    st = ctx.vehicle
    q = st.body.q
    vb = rotate(conj(q), st.velocity)  # body-frame velocity
    wb = st.body.rates
    nan_cov = [math.nan] + [0.0] * 20
    ctx.tx.odometry_send(
        int(ctx.t * 1e6),
        mav.MAV_FRAME_LOCAL_NED,
        mav.MAV_FRAME_BODY_FRD,
        st.position[0],
        st.position[1],
        st.position[2],
        list(q),
        vb[0],
        vb[1],
        vb[2],
        wb[0],
        wb[1],
        wb[2],
        nan_cov,
        nan_cov,
        0,
        mav.MAV_ESTIMATOR_TYPE_GPS,
        100,
    )


def send_attitude(ctx: SimContext) -> None:
    roll, pitch, yaw = ctx.vehicle.attitude_rpy
    w = ctx.vehicle.body.rates
    ctx.tx.attitude_send(ctx.boot_ms(), roll, pitch, yaw, w[0], w[1], w[2])


def send_attitude_quaternion(ctx: SimContext) -> None:
    q, w = ctx.vehicle.body.q, ctx.vehicle.body.rates
    ctx.tx.attitude_quaternion_send(ctx.boot_ms(), q[0], q[1], q[2], q[3], w[0], w[1], w[2])


def send_global_position(ctx: SimContext) -> None:
    if not ctx.global_ok():
        return
    st = ctx.vehicle
    lat, lon, alt = ctx.geodetic(st.position)
    hdg = int(math.degrees(st.attitude_rpy[2]) % 360 * 100)
    v = st.velocity
    ctx.tx.global_position_int_send(
        ctx.boot_ms(),
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt * 1000),
        round(-st.position[2] * 1000),
        round(v[0] * 100),
        round(v[1] * 100),
        round(v[2] * 100),
        hdg,
    )


def send_gps_raw(ctx: SimContext) -> None:
    ok = ctx.global_ok()
    lat, lon, alt = ctx.geodetic(ctx.vehicle.position)
    v = ctx.vehicle.velocity
    ctx.tx.gps_raw_int_send(
        int(ctx.t * 1e6),
        mav.GPS_FIX_TYPE_3D_FIX if ok else mav.GPS_FIX_TYPE_NO_FIX,
        round(lat * 1e7) if ok else 0,
        round(lon * 1e7) if ok else 0,
        round(alt * 1000) if ok else 0,
        70 if ok else 9999,
        100 if ok else 9999,
        int(math.hypot(v[0], v[1]) * 100),
        65535,
        10 if ok else 0,
    )


# ---------------------------------------------------------------------- status


def send_heartbeat(ctx: SimContext) -> None:
    f = ctx.flight
    base = px4modes.BASE_MODE_DISARMED | (px4modes.MAV_MODE_FLAG_SAFETY_ARMED if f.armed else 0)
    state = mav.MAV_STATE_ACTIVE if f.armed else mav.MAV_STATE_STANDBY
    ctx.tx.heartbeat_send(
        mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base, px4modes.custom_mode(f.mode), state
    )


def current_mode_message(ctx: SimContext) -> mavlink.MAVLink_message:
    """CURRENT_MODE: the mode flown and the one the user asked for (OFFBOARD while its
    loss failsafe flies another)."""
    f = ctx.flight
    intended = "OFFBOARD" if f.offboard_failsafe else f.mode
    payload = struct.pack(
        "<IIB",
        px4modes.custom_mode(f.mode),
        px4modes.custom_mode(intended),
        _STANDARD_MODES.get(f.mode, 0),
    )
    return _RawMessage(mav.MSG_CURRENT_MODE, "CURRENT_MODE", mav.CURRENT_MODE_CRC_EXTRA, payload)


def _battery_electrics(ctx: SimContext) -> tuple[float, float]:
    volts = ctx.params.battery_cells * (3.5 + 0.7 * ctx.battery / 100.0)
    amps = 18.0 if ctx.flight.armed else 0.5
    return volts, amps


def send_sys_status(ctx: SimContext) -> None:
    present = _SENSORS_ALWAYS | _SENSOR_GPS | _SENSOR_BATTERY
    health = _SENSORS_ALWAYS
    if ctx.global_ok():
        health |= _SENSOR_GPS
    if ctx.battery >= 100.0 * ctx.param_values["BAT_LOW_THR"]:
        health |= _SENSOR_BATTERY
    if ctx.flight.rc_present:
        present |= _SENSOR_RC
        health |= _SENSOR_RC
    if ctx.armable() or ctx.flight.armed:
        health |= _PREARM
    present |= _PREARM
    volts, amps = _battery_electrics(ctx)
    battery = round(ctx.battery)
    load = 150
    ctx.tx.sys_status_send(
        present,
        present,
        health,
        load,
        int(volts * 1000),
        int(amps * 100),
        battery,
        0,
        0,
        0,
        0,
        0,
        0,
    )


def send_battery_status(ctx: SimContext) -> None:
    volts, amps = _battery_electrics(ctx)
    voltages = [int(volts * 1000)] + [65535] * 9
    ctx.tx.battery_status_send(
        0,
        mav.MAV_BATTERY_FUNCTION_ALL,
        mav.MAV_BATTERY_TYPE_LIPO,
        2500,
        voltages,
        int(amps * 100),
        -1,
        -1,
        round(ctx.battery),
    )


def send_extended_sys_state(ctx: SimContext) -> None:
    f = ctx.flight
    if f.landed:
        landed = mav.MAV_LANDED_STATE_ON_GROUND
    elif f.mode == "TAKEOFF":
        landed = mav.MAV_LANDED_STATE_TAKEOFF
    elif f.mode == "LAND" or (f.mode == "RTL" and f.rtl_phase == "land"):
        landed = mav.MAV_LANDED_STATE_LANDING
    else:
        landed = mav.MAV_LANDED_STATE_IN_AIR
    ctx.tx.extended_sys_state_send(mav.MAV_VTOL_STATE_UNDEFINED, landed)


def send_home_position(ctx: SimContext) -> None:
    if not ctx.local_ok():
        return
    p = ctx.params
    ctx.tx.home_position_send(
        round(p.home_lat_deg * 1e7),
        round(p.home_lon_deg * 1e7),
        round(p.home_alt_m * 1000),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        int(ctx.t * 1e6),
    )


def send_system_time(ctx: SimContext) -> None:
    ctx.tx.system_time_send(int(time.time() * 1e6), ctx.boot_ms())


def send_autopilot_version(ctx: SimContext, local_port: int) -> None:
    major, minor, patch = PX4_VERSION
    sw = (major << 24) | (minor << 16) | (patch << 8) | FIRMWARE_VERSION_TYPE_OFFICIAL
    uid = (0x5349_4D00 << 32) | local_port  # stable per instance, like a board UID
    no_version = [0] * 8
    ctx.tx.autopilot_version_send(
        PX4_CAPABILITIES, sw, 0, 0, 0, no_version, no_version, no_version, 0x26AC, 0x0010, uid
    )


SENDERS: dict[int, Callable[[SimContext], None]] = {
    mav.MSG_HEARTBEAT: send_heartbeat,
    mav.MSG_LOCAL_POSITION_NED: send_local_position,
    mav.MSG_ODOMETRY: send_odometry,
    mav.MSG_ATTITUDE: send_attitude,
    mav.MSG_ATTITUDE_QUATERNION: send_attitude_quaternion,
    mav.MSG_GLOBAL_POSITION_INT: send_global_position,
    mav.MSG_GPS_RAW_INT: send_gps_raw,
    mav.MSG_SYS_STATUS: send_sys_status,
    mav.MSG_EXTENDED_SYS_STATE: send_extended_sys_state,
    mav.MSG_BATTERY_STATUS: send_battery_status,
    mav.MSG_HOME_POSITION: send_home_position,
    mav.MSG_SYSTEM_TIME: send_system_time,
}


class TelemetryStream:
    """The per-message schedule (PX4's intervals), HOME_POSITION as soon as home is set,
    replies to REQUEST_MESSAGE, and EVENTs numbered like PX4's event sequence."""

    def __init__(self, ctx: SimContext, local_port: int) -> None:
        self._ctx = ctx
        self._local_port = local_port
        self._intervals = dict(DEFAULT_INTERVALS)
        self._next_due: dict[int, float] = dict.fromkeys(self._intervals, 0.0)
        self._home_sent_once = False
        self._event_seq = 0
        self.event_log: list[tuple[float, Event]] = []
        # what CURRENT_MODE last reported, and when (its vehicle_status condition)
        self._mode_sent: tuple[tuple[str, bool, bool], float] | None = None

    def set_interval(self, msg_id: int, interval_us: float) -> int:
        """SET_MESSAGE_INTERVAL: < 0 stops, 0 restores the default; the MAV_RESULT.
        HEARTBEAT's own rate is refused, as PX4's mavlink_receiver.cpp does (FAILED)."""
        if math.isnan(interval_us):
            interval_us = 0.0
        if msg_id == mav.MSG_HEARTBEAT:
            return mav.MAV_RESULT_FAILED
        if msg_id not in DEFAULT_INTERVALS:
            return mav.MAV_RESULT_UNSUPPORTED
        if interval_us < 0:
            self._intervals[msg_id] = math.inf
        elif interval_us == 0:
            self._intervals[msg_id] = DEFAULT_INTERVALS[msg_id]
        else:
            self._intervals[msg_id] = interval_us * 1e-6
        self._next_due[msg_id] = self._ctx.t
        return mav.MAV_RESULT_ACCEPTED

    def can_send(self, msg_id: int) -> bool:
        """Whether REQUEST_MESSAGE for ``msg_id`` is one this autopilot answers."""
        return msg_id == mav.MSG_AUTOPILOT_VERSION or msg_id in DEFAULT_INTERVALS

    def send_due(self) -> None:
        t = self._ctx.t
        if not self._home_sent_once and self._ctx.local_ok():
            # PX4 publishes HOME_POSITION as soon as home is set, not at the next slot.
            self.send_now(mav.MSG_HOME_POSITION)
        for msg_id, due in self._next_due.items():
            if t + 1e-9 >= due:
                interval = self._intervals[msg_id]
                if not math.isfinite(interval):
                    self._next_due[msg_id] = math.inf
                    continue
                if msg_id != mav.MSG_CURRENT_MODE or self._status_published():
                    self.send_now(msg_id)
                nxt = due + interval
                self._next_due[msg_id] = nxt if nxt > t else t + interval

    def _status_published(self) -> bool:
        """Whether Commander has published vehicle_status since the last CURRENT_MODE: on
        every change of what it reports and every STATUS_PERIOD_S."""
        f = self._ctx.flight
        key = (f.mode, f.armed, f.offboard_failsafe)
        return (
            self._mode_sent is None
            or self._mode_sent[0] != key
            or self._ctx.t - self._mode_sent[1] >= STATUS_PERIOD_S - 1e-9
        )

    def send_now(self, msg_id: int) -> None:
        ctx = self._ctx
        if msg_id == mav.MSG_AUTOPILOT_VERSION:
            send_autopilot_version(ctx, self._local_port)
            return
        if msg_id == mav.MSG_CURRENT_MODE:
            f = ctx.flight
            self._mode_sent = ((f.mode, f.armed, f.offboard_failsafe), ctx.t)
            ctx.tx.send(current_mode_message(ctx))
            return
        sender = SENDERS.get(msg_id)
        if sender is None:
            return
        sender(ctx)
        if msg_id == mav.MSG_HOME_POSITION and ctx.local_ok():
            self._home_sent_once = True
        elif msg_id == mav.MSG_SYS_STATUS and ctx.local_ok() and not ctx.global_ok():
            # MAVSDK 4 recomputes is_local_position_ok from SYS_STATUS as "GPS, flow or
            # vision healthy" and sets it again on each LOCAL_POSITION_NED. PX4's stream
            # order makes the latter win; send one right behind so the flag does not
            # flicker while the local estimate is valid but GPS is not yet.
            send_local_position(ctx)
            lp = mav.MSG_LOCAL_POSITION_NED
            self._next_due[lp] = ctx.t + self._intervals[lp]

    def send_event(self, event: Event) -> None:
        """A MAVLink EVENT (id 410) to everyone, numbered like PX4's event sequence."""
        ctx = self._ctx
        self._event_seq = (self._event_seq + 1) & 0xFFFF
        self.event_log.append((ctx.t, event))
        payload = event_payload(event, ctx.boot_ms(), self._event_seq)
        ctx.tx.send(_RawMessage(EVENT_MSG_ID, "EVENT", EVENT_CRC_EXTRA, payload))
