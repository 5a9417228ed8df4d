"""Simulator settings (``SimParams``) and the PX4 parameter table the autopilot serves.

Two kinds of knobs live here. ``SimParams`` are properties of the simulated airframe and
of the simulator itself (thrust, lags, boot timings, home point): a real PX4 does not
expose them. ``PX4_PARAMETERS`` are PX4's own parameters, with PX4 v1.16's names, types
and defaults, served over the MAVLink parameter protocol; the ones the flight logic reads
(MIS_TAKEOFF_ALT, MPC_*, COM_OF_LOSS_T, COM_OBL_RC_ACT, TRIG_MODE, ...) change its
behaviour exactly where PX4's do, TRIG_MODE only at boot.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from onboard.sim.airframe import SIH_DEFAULTS
from onboard.sim.hover_thrust import HTE_PARAMETERS
from onboard.sim.px4_control import CONTROL_DEFAULTS

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True)
class SimParams:
    """The simulated airframe and simulator timings (SI units).

    The airframe and the controller are not here: they are PX4's own parameters
    (SIH_*, MPC_*, MC_*) in ``PX4_PARAMETERS``. What remains are the simulator's clock
    and PX4 SITL's boot and failsafe timings as measured through MAVSDK 4.1.
    """

    physics_rate_hz: float = 250.0
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    local_position_after_s: float = 1.0
    global_position_after_s: float = 4.0
    auto_approach_gain: float = 0.5
    land_detect_s: float = 4.5
    offboard_loss_detect_s: float = 0.06  # beyond COM_OF_LOSS_T: PX4's failsafe cadence
    offboard_regain_s: float = 0.1
    posctl_no_rc_descent_m_s: float = 0.85
    battery_percent: float = 100.0
    battery_drain_armed_pct_s: float = 0.03
    battery_drain_idle_pct_s: float = 0.002
    battery_cells: int = 4
    system_id: int = 1
    component_id: int = 1
    # Seed of SIH's sensor noise under EKF2's estimate (onboard.sim.estimator); None flies
    # on the true state. Off by default: the fast tests assert noise-free figures.
    sensor_noise_seed: int | None = None

    def __post_init__(self) -> None:
        seed = self.sensor_noise_seed
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise ValueError(f"SimParams.sensor_noise_seed must be an int or None, got {seed!r}")
        positive = (
            "physics_rate_hz",
            "auto_approach_gain",
            "offboard_regain_s",
        )
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"SimParams.{name} must be a finite number > 0, got {value!r}")
        non_negative = (
            "local_position_after_s",
            "global_position_after_s",
            "land_detect_s",
            "offboard_loss_detect_s",
            "posctl_no_rc_descent_m_s",
            "battery_drain_armed_pct_s",
            "battery_drain_idle_pct_s",
        )
        for name in non_negative:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"SimParams.{name} must be a finite number >= 0, got {value!r}")
        if not -90.0 <= self.home_lat_deg <= 90.0:
            raise ValueError(
                f"SimParams.home_lat_deg must be in [-90, 90], got {self.home_lat_deg}"
            )
        if not -180.0 <= self.home_lon_deg <= 180.0:
            raise ValueError(
                f"SimParams.home_lon_deg must be in [-180, 180], got {self.home_lon_deg}"
            )
        if not 0.0 <= self.battery_percent <= 100.0:
            raise ValueError(
                f"SimParams.battery_percent must be in [0, 100], got {self.battery_percent}"
            )
        if self.global_position_after_s < self.local_position_after_s:
            raise ValueError("SimParams.global_position_after_s must be >= local_position_after_s")
        if not 1 <= self.system_id <= 255:
            raise ValueError(f"SimParams.system_id must be in [1, 255], got {self.system_id}")
        if not 1 <= self.battery_cells <= 14:
            raise ValueError(
                f"SimParams.battery_cells must be in [1, 14], got {self.battery_cells}"
            )


# name -> (MAV_PARAM_TYPE, PX4 v1.16 default). Order is the index order served.
PX4_PARAMETERS: dict[str, tuple[int, float]] = {
    "MIS_TAKEOFF_ALT": (MAV_PARAM_TYPE_REAL32, 2.5),
    "MPC_XY_CRUISE": (MAV_PARAM_TYPE_REAL32, 5.0),
    "MPC_XY_VEL_MAX": (MAV_PARAM_TYPE_REAL32, 12.0),
    "MPC_Z_VEL_MAX_UP": (MAV_PARAM_TYPE_REAL32, 3.0),
    "MPC_Z_VEL_MAX_DN": (MAV_PARAM_TYPE_REAL32, 1.5),
    "MPC_TKO_SPEED": (MAV_PARAM_TYPE_REAL32, 1.5),
    "MPC_TKO_RAMP_T": (MAV_PARAM_TYPE_REAL32, 3.0),
    "MPC_LAND_SPEED": (MAV_PARAM_TYPE_REAL32, 0.7),
    "MPC_LAND_ALT1": (MAV_PARAM_TYPE_REAL32, 10.0),
    "MPC_LAND_ALT2": (MAV_PARAM_TYPE_REAL32, 5.0),
    "MPC_LAND_ALT3": (MAV_PARAM_TYPE_REAL32, 1.0),
    "MPC_LAND_CRWL": (MAV_PARAM_TYPE_REAL32, 0.3),
    "SIH_DISTSNSR_MAX": (MAV_PARAM_TYPE_REAL32, 100.0),
    "MPC_ACC_HOR": (MAV_PARAM_TYPE_REAL32, 3.0),
    "MPC_ACC_UP_MAX": (MAV_PARAM_TYPE_REAL32, 4.0),
    "MPC_Z_V_AUTO_UP": (MAV_PARAM_TYPE_REAL32, 3.0),
    "MPC_ACC_DOWN_MAX": (MAV_PARAM_TYPE_REAL32, 3.0),
    "MPC_TILTMAX_AIR": (MAV_PARAM_TYPE_REAL32, 45.0),
    "MPC_THR_HOVER": (MAV_PARAM_TYPE_REAL32, 0.5),
    "MPC_THR_MIN": (MAV_PARAM_TYPE_REAL32, 0.12),
    "MPC_USE_HTE": (MAV_PARAM_TYPE_INT32, 1),
    **{
        name: (MAV_PARAM_TYPE_REAL32, value)
        for name, value in HTE_PARAMETERS.items()
        if name != "MPC_USE_HTE"
    },
    "COM_OF_LOSS_T": (MAV_PARAM_TYPE_REAL32, 1.0),
    "COM_OBL_RC_ACT": (MAV_PARAM_TYPE_INT32, 0),
    "COM_DISARM_LAND": (MAV_PARAM_TYPE_REAL32, 2.0),
    "COM_SPOOLUP_TIME": (MAV_PARAM_TYPE_REAL32, 1.0),
    "COM_DISARM_PRFLT": (MAV_PARAM_TYPE_REAL32, 10.0),
    "COM_RC_IN_MODE": (MAV_PARAM_TYPE_INT32, 3),
    "COM_RCL_EXCEPT": (MAV_PARAM_TYPE_INT32, 0),
    "NAV_RCL_ACT": (MAV_PARAM_TYPE_INT32, 2),
    "NAV_DLL_ACT": (MAV_PARAM_TYPE_INT32, 0),
    "NAV_ACC_RAD": (MAV_PARAM_TYPE_REAL32, 2.0),  # rc.mc_defaults (10 in navigator_params.c)
    "RTL_RETURN_ALT": (MAV_PARAM_TYPE_REAL32, 30.0),
    "RTL_DESCEND_ALT": (MAV_PARAM_TYPE_REAL32, 10.0),
    "RTL_MIN_DIST": (MAV_PARAM_TYPE_REAL32, 10.0),
    "RTL_CONE_ANG": (MAV_PARAM_TYPE_INT32, 45),
    "TRIG_MODE": (MAV_PARAM_TYPE_INT32, 0),
    "TRIG_INTERFACE": (MAV_PARAM_TYPE_INT32, 3),
    "BAT_LOW_THR": (MAV_PARAM_TYPE_REAL32, 0.15),
    "BAT_CRIT_THR": (MAV_PARAM_TYPE_REAL32, 0.07),
    "BAT_EMERGEN_THR": (MAV_PARAM_TYPE_REAL32, 0.05),
    "BAT1_N_CELLS": (MAV_PARAM_TYPE_INT32, 4),
    "MAV_SYS_ID": (MAV_PARAM_TYPE_INT32, 1),
    "SYS_AUTOSTART": (MAV_PARAM_TYPE_INT32, 10040),
    "CAL_ACC0_ID": (MAV_PARAM_TYPE_INT32, 1310988),
    "CAL_GYRO0_ID": (MAV_PARAM_TYPE_INT32, 1310988),
    "CAL_MAG0_ID": (MAV_PARAM_TYPE_INT32, 197388),
    "SYS_HITL": (MAV_PARAM_TYPE_INT32, 0),
    **{name: (MAV_PARAM_TYPE_REAL32, value) for name, value in SIH_DEFAULTS.items()},
    **{
        name: (MAV_PARAM_TYPE_REAL32, value)
        for name, value in CONTROL_DEFAULTS.items()
        if name not in ("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN")
        and name not in ("MPC_TILTMAX_AIR", "MPC_THR_MIN")
    },
}

# Parameters PX4 reads only at boot: a PARAM_SET is stored and echoed but the running
# value the autopilot acts on stays the boot value until restart.
BOOT_ONLY_PARAMETERS = frozenset({"TRIG_MODE", "TRIG_INTERFACE", "SYS_AUTOSTART", "MAV_SYS_ID"})


def parse_param_assignment(text: str) -> tuple[str, float]:
    """``"NAME=VALUE"`` (the ``--param`` flag) -> (NAME, value); a clear error otherwise."""
    if "=" not in text:
        raise ValueError(f"--param expects NAME=VALUE, got {text!r}")
    name, _, raw = text.partition("=")
    name = name.strip().upper()
    if name not in PX4_PARAMETERS:
        raise ValueError(f"--param {name}: unknown parameter (known: {', '.join(PX4_PARAMETERS)})")
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(f"--param {name}: value {raw!r} is not a number") from None
    check_param_value(name, value)
    return name, value


def check_param_value(name: str, value: float) -> None:
    """Reject a value that cannot be stored in ``name``'s PX4 type."""
    if name not in PX4_PARAMETERS:
        raise ValueError(f"unknown PX4 parameter {name!r}")
    ptype, _ = PX4_PARAMETERS[name]
    if not math.isfinite(value):
        raise ValueError(f"parameter {name}: value must be finite, got {value}")
    if ptype == MAV_PARAM_TYPE_INT32 and (value != int(value) or not -(2**31) <= value < 2**31):
        raise ValueError(f"parameter {name} is INT32: {value} is not a 32-bit integer")


def encode_param_value(ptype: int, value: float) -> float:
    """The float carried in PARAM_VALUE: PX4 encodes INT32 bytewise (PARAM_ENCODE_BYTEWISE)."""
    if ptype == MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def decode_param_bytes(ptype: int, raw4: bytes) -> float:
    """The value of a PARAM_SET's 4 raw ``param_value`` bytes for parameter type ``ptype``."""
    if ptype == MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", raw4)[0])
    return float(struct.unpack("<f", raw4)[0])
