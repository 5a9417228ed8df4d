"""PX4 v1.16's multicopter control cascade (pure): position -> velocity -> thrust vector ->
attitude -> body rates -> torque -> motors.

Followed from the PX4 v1.16.0 sources, not fitted:

- ``mc_pos_control/PositionControl/PositionControl.cpp``: P on position added to the
  velocity feed-forward, the horizontal speed limit with priority to the position error
  (``ControlMath::constrainXY``), PID on velocity with the D term on the measured
  acceleration (velocity derivative low-passed at ``MPC_VELD_LP``), the acceleration
  feed-forward added, thrust from acceleration through the hover thrust with horizontal
  and vertical acceleration decoupled (``MPC_ACC_DECOUPLE`` 1), the tilt limit
  ``MPC_TILTMAX_AIR``, thrust saturation with vertical priority and the
  ``MPC_THR_XY_MARG`` horizontal margin, vertical and tracking (horizontal) anti-windup;
- ``ControlMath::bodyzToAttitude``: the attitude setpoint from the thrust direction and yaw;
- ``mc_att_control/AttitudeControl/AttitudeControl.cpp``: the reduced (tilt-first)
  quaternion attitude P controller with ``MC_YAW_WEIGHT`` and the rate limits;
- ``lib/rate_control/rate_control.cpp``: rate PID with the D term on angular
  acceleration and the integrator's i-factor and limits;
- the control allocator's pseudo-inverse for the SIH quad-X geometry
  (``CA_ROTOR*`` of airframe 10040, normalised as ``ControlAllocationPseudoInverse``
  does): roll / pitch torque +-1/sqrt(2) per motor, yaw +-1, thrust 1.

The hover thrust is PX4's estimate of it (:mod:`onboard.sim.hover_thrust`, ``MPC_USE_HTE`` 1),
taken through ``updateHoverThrust``; ``MPC_THR_HOVER`` until that estimate is valid.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from onboard.constants import GRAVITY as G
from onboard.rotation import Quat, Vec3, from_dcm_columns

OptVec3 = tuple[float | None, float | None, float | None]

# PX4 v1.16 defaults of the parameters this cascade reads (mc_pos_control, mc_att_control,
# mc_rate_control parameter files).
CONTROL_DEFAULTS: dict[str, float] = {
    "MPC_XY_P": 0.95,
    "MPC_Z_P": 1.0,
    "MPC_XY_VEL_P_ACC": 1.8,
    "MPC_XY_VEL_I_ACC": 0.4,
    "MPC_XY_VEL_D_ACC": 0.2,
    "MPC_Z_VEL_P_ACC": 4.0,
    "MPC_Z_VEL_I_ACC": 2.0,
    "MPC_Z_VEL_D_ACC": 0.0,
    "MPC_XY_VEL_MAX": 12.0,
    "MPC_Z_VEL_MAX_UP": 3.0,
    "MPC_Z_VEL_MAX_DN": 1.5,
    "MPC_TILTMAX_AIR": 45.0,
    "MPC_THR_MIN": 0.12,
    "MPC_THR_MAX": 1.0,
    "MPC_THR_XY_MARG": 0.3,
    "MPC_VELD_LP": 5.0,
    "MC_ROLL_P": 6.5,
    "MC_PITCH_P": 6.5,
    "MC_YAW_P": 2.8,
    "MC_YAW_WEIGHT": 0.4,
    "MC_ROLLRATE_MAX": 220.0,
    "MC_PITCHRATE_MAX": 220.0,
    "MC_YAWRATE_MAX": 200.0,
    "MC_ROLLRATE_P": 0.15,
    "MC_ROLLRATE_I": 0.2,
    "MC_ROLLRATE_D": 0.003,
    "MC_ROLLRATE_K": 1.0,
    "MC_RR_INT_LIM": 0.3,
    "MC_PITCHRATE_P": 0.15,
    "MC_PITCHRATE_I": 0.2,
    "MC_PITCHRATE_D": 0.003,
    "MC_PITCHRATE_K": 1.0,
    "MC_PR_INT_LIM": 0.3,
    "MC_YAWRATE_P": 0.2,
    "MC_YAWRATE_I": 0.1,
    "MC_YAWRATE_D": 0.0,
    "MC_YAWRATE_K": 1.0,
    "MC_YR_INT_LIM": 0.3,
    "IMU_DGYRO_CUTOFF": 30.0,
}


def _lp_alpha(dt: float, cutoff_hz: float) -> float:
    """First-order low-pass weight (PX4's AlphaFilter::setCutoffFreq)."""
    if cutoff_hz <= 0.0:
        return 1.0
    tau = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt / (tau + dt)


def _constrain_xy(
    v0: tuple[float, float], v1: tuple[float, float], vmax: float
) -> tuple[float, float]:
    """``ControlMath::constrainXY``: limit ``|v0 + v1|`` to ``vmax``, ``v0`` first."""
    sx, sy = v0[0] + v1[0], v0[1] + v1[1]
    if math.hypot(sx, sy) <= vmax:
        return sx, sy
    n0 = math.hypot(v0[0], v0[1])
    if n0 >= vmax or math.hypot(v1[0] - v0[0], v1[1] - v0[1]) < 0.001:
        return (v0[0] / n0 * vmax, v0[1] / n0 * vmax) if n0 > 0 else (0.0, 0.0)
    n1 = math.hypot(v1[0], v1[1])
    if n0 < 0.001:
        return (v1[0] / n1 * vmax, v1[1] / n1 * vmax)
    u = (v1[0] / n1, v1[1] / n1)
    m = u[0] * v0[0] + u[1] * v0[1]
    c = v0[0] * v0[0] + v0[1] * v0[1] - vmax * vmax
    s = -m + math.sqrt(m * m - c)
    return (v0[0] + u[0] * s, v0[1] + u[1] * s)


def _limit_tilt(bz: Vec3, max_angle: float) -> Vec3:
    """``ControlMath::limitTilt`` against the world z axis (0, 0, 1)."""
    d = max(-1.0, min(1.0, bz[2]))
    angle = min(math.acos(d), max_angle)
    rx, ry = bz[0], bz[1]
    n = math.hypot(rx, ry)
    if n * n < 1.2e-7:
        rx, ry, n = 1.0, 0.0, 1.0
    s = math.sin(angle)
    return (s * rx / n, s * ry / n, math.cos(angle))


@dataclass
class PositionControl:
    """PX4's ``PositionControl`` with its states (integrator, velocity-derivative filter)."""

    params: Mapping[str, float]
    hover_thrust: float
    vel_int: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    vel_dot: Vec3 = (0.0, 0.0, 0.0)
    _vel_prev: Vec3 | None = None
    _acc_sp_z: float = 0.0

    def reset(self) -> None:
        self.vel_int = [0.0, 0.0, 0.0]
        self.vel_dot = (0.0, 0.0, 0.0)
        self._vel_prev = None
        self._acc_sp_z = 0.0

    def update_hover_thrust(self, hover_thrust: float) -> None:
        """``updateHoverThrust``: a new hover-thrust estimate, with the vertical integrator
        moved so that the last thrust is what the new estimate would have commanded."""
        previous, self.hover_thrust = self.hover_thrust, hover_thrust
        a = self._acc_sp_z
        self.vel_int[2] += (a - G) * previous / hover_thrust + G - a

    def _p(self, name: str) -> float:
        return float(self.params.get(name, CONTROL_DEFAULTS[name]))

    def _update_vel_dot(self, vel: Vec3, dt: float) -> None:
        if self._vel_prev is not None and dt > 0.0:
            a = _lp_alpha(dt, self._p("MPC_VELD_LP"))
            raw = [(vel[i] - self._vel_prev[i]) / dt for i in range(3)]
            vx, vy, vz = self.vel_dot
            self.vel_dot = (vx + a * (raw[0] - vx), vy + a * (raw[1] - vy), vz + a * (raw[2] - vz))
        self._vel_prev = vel

    def _velocity_setpoint(
        self, pos_sp: OptVec3, vel_ff: OptVec3, pos: Vec3, lim_up: float
    ) -> list[float | None]:
        kp = (self._p("MPC_XY_P"), self._p("MPC_XY_P"), self._p("MPC_Z_P"))
        vp = [0.0, 0.0, 0.0]
        vsp: list[float | None] = list(vel_ff)
        for i in range(3):
            target = pos_sp[i]
            if target is not None:
                vp[i] = kp[i] * (target - pos[i])
                vsp[i] = vp[i] + (vsp[i] or 0.0)
        if vsp[0] is not None and vsp[1] is not None:
            ff = (vsp[0] - vp[0], vsp[1] - vp[1])
            vsp[0], vsp[1] = _constrain_xy((vp[0], vp[1]), ff, self._p("MPC_XY_VEL_MAX"))
        if vsp[2] is not None:
            # math::constrain(v, -up, down): the lower bound wins where they cross, as at
            # the start of the takeoff ramp (a downward "up" limit, no thrust)
            low, high = -lim_up, self._p("MPC_Z_VEL_MAX_DN")
            vsp[2] = low if vsp[2] < low else min(vsp[2], high)
        return vsp

    def _thrust_from_acc(self, acc: list[float], thr_min: float) -> list[float]:
        """``_accelerationControl`` with MPC_ACC_DECOUPLE = 1."""
        n = math.sqrt(acc[0] ** 2 + acc[1] ** 2 + G * G)
        bz = _limit_tilt(
            (-acc[0] / n, -acc[1] / n, G / n), math.radians(self._p("MPC_TILTMAX_AIR"))
        )
        thr_z = acc[2] * (self.hover_thrust / G) - self.hover_thrust
        collective = min(thr_z / bz[2], -thr_min)
        return [bz[0] * collective, bz[1] * collective, bz[2] * collective]

    def update(
        self,
        pos_sp: OptVec3,
        vel_ff: OptVec3,
        acc_ff: OptVec3,
        pos: Vec3,
        vel: Vec3,
        dt: float,
        *,
        vel_limit_up: float | None = None,
        thr_min: float | None = None,
    ) -> Vec3:
        """One control step: the normalised thrust vector (NED) for the attitude loop.

        ``vel_limit_up`` (m/s, positive up; MPC_Z_VEL_MAX_UP when None) and ``thr_min``
        (MPC_THR_MIN when None) are ``setVelocityLimits`` / ``setThrustLimits``: the
        takeoff ramp (:mod:`onboard.sim.takeoff`) moves both before the vehicle flies.
        """
        self._update_vel_dot(vel, dt)
        self.vel_int[2] = min(max(self.vel_int[2], -G), G)
        lim_up = self._p("MPC_Z_VEL_MAX_UP") if vel_limit_up is None else vel_limit_up
        lim_thr_min = max(self._p("MPC_THR_MIN") if thr_min is None else thr_min, 1e-3)
        vsp = self._velocity_setpoint(pos_sp, vel_ff, pos, lim_up)
        kvp = (self._p("MPC_XY_VEL_P_ACC"), self._p("MPC_XY_VEL_P_ACC"), self._p("MPC_Z_VEL_P_ACC"))
        kvi = (self._p("MPC_XY_VEL_I_ACC"), self._p("MPC_XY_VEL_I_ACC"), self._p("MPC_Z_VEL_I_ACC"))
        kvd = (self._p("MPC_XY_VEL_D_ACC"), self._p("MPC_XY_VEL_D_ACC"), self._p("MPC_Z_VEL_D_ACC"))
        err = [0.0, 0.0, 0.0]
        acc = [a if a is not None else 0.0 for a in acc_ff]
        for i in range(3):
            wanted = vsp[i]
            if wanted is not None:
                err[i] = wanted - vel[i]
                acc[i] += kvp[i] * err[i] + self.vel_int[i] - kvd[i] * self.vel_dot[i]
        self._acc_sp_z = acc[2]
        thr = self._thrust_from_acc(acc, lim_thr_min)
        self._saturate_and_integrate(thr, acc, err, kvi, kvp[0], dt, lim_thr_min)
        return (thr[0], thr[1], thr[2])

    def _saturate_and_integrate(
        self,
        thr: list[float],
        acc: list[float],
        err: list[float],
        kvi: Vec3,
        kvp_xy: float,
        dt: float,
        thr_min: float,
    ) -> None:
        thr_max = self._p("MPC_THR_MAX")
        if (thr[2] >= -thr_min and err[2] >= 0.0) or (thr[2] <= -thr_max and err[2] <= 0.0):
            err[2] = 0.0
        xy = math.hypot(thr[0], thr[1])
        allocated = min(xy, self._p("MPC_THR_XY_MARG"))
        thr[2] = max(thr[2], -math.sqrt(max(thr_max * thr_max - allocated * allocated, 0.0)))
        xy_max_sq = thr_max * thr_max - thr[2] * thr[2]
        xy_max = math.sqrt(xy_max_sq) if xy_max_sq > 0.0 else 0.0
        if xy > xy_max:
            thr[0], thr[1] = thr[0] / xy * xy_max, thr[1] / xy * xy_max
        k = G / self.hover_thrust
        prod = (thr[0] * k, thr[1] * k)
        if acc[0] ** 2 + acc[1] ** 2 > prod[0] ** 2 + prod[1] ** 2:
            arw = 2.0 / kvp_xy
            err[0] -= arw * (acc[0] - prod[0])
            err[1] -= arw * (acc[1] - prod[1])
        for i in range(3):
            self.vel_int[i] += err[i] * kvi[i] * dt


def attitude_setpoint(thr: Vec3, yaw_sp: float) -> tuple[Quat, float]:
    """``ControlMath::thrustToAttitude``: (attitude quaternion, collective thrust)."""
    n = math.sqrt(thr[0] ** 2 + thr[1] ** 2 + thr[2] ** 2)
    bz = (-thr[0] / n, -thr[1] / n, -thr[2] / n) if n > 1e-6 else (0.0, 0.0, 1.0)
    yc = (-math.sin(yaw_sp), math.cos(yaw_sp), 0.0)
    bx = (
        yc[1] * bz[2] - yc[2] * bz[1],
        yc[2] * bz[0] - yc[0] * bz[2],
        yc[0] * bz[1] - yc[1] * bz[0],
    )
    if bz[2] < 0.0:
        bx = (-bx[0], -bx[1], -bx[2])
    nx = math.sqrt(bx[0] ** 2 + bx[1] ** 2 + bx[2] ** 2)
    bx = (bx[0] / nx, bx[1] / nx, bx[2] / nx)
    by = (
        bz[1] * bx[2] - bz[2] * bx[1],
        bz[2] * bx[0] - bz[0] * bx[2],
        bz[0] * bx[1] - bz[1] * bx[0],
    )
    return from_dcm_columns(bx, by, bz), n
