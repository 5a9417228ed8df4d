"""Point-mass multicopter with a PX4-like cascaded position controller (pure, no I/O).

The vehicle is a point mass in PX4 local NED (x north, y east, z down, gravity +z):
``r' = v``, ``v' = a``. The controller mirrors PX4's multicopter position control:
position P -> velocity PID (with feed-forward of the setpoint velocity and acceleration)
-> acceleration, then the thrust vector ``f = a - g`` is saturated inside the thrust ball
``|f| <= u_max`` with PX4's vertical priority and the tilt limit. The produced
acceleration reaches the airframe through a first-order lag ``tau_thrust`` (rotor and
attitude dynamics) and the setpoint enters the controller ``setpoint_delay_s`` late
(PX4's offboard -> trajectory -> estimator pipeline). Those two elements are what
reproduce the tracking lag, overshoot and settling measured on PX4 v1.16 SITL.

Everything here is plain floats in 3-tuples: at 250 Hz in one Python thread, numpy's
per-call overhead on 3-vectors would cost more than the arithmetic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

Vec3 = tuple[float, float, float]

G = 9.81
GRAVITY_NED: Vec3 = (0.0, 0.0, G)
ZERO: Vec3 = (0.0, 0.0, 0.0)


def add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(a: Vec3, k: float) -> Vec3:
    return (a[0] * k, a[1] * k, a[2] * k)


def norm(a: Vec3) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@dataclass(frozen=True)
class ControllerGains:
    """PX4 multicopter position-control gains (names from PX4's MPC_* parameters).

    Defaults are PX4 v1.16's: MPC_XY_P 0.95, MPC_Z_P 1.0, MPC_XY_VEL_P_ACC 1.8,
    MPC_XY_VEL_I_ACC 0.4, MPC_XY_VEL_D_ACC 0.2, MPC_Z_VEL_P_ACC 4.0, MPC_Z_VEL_I_ACC 2.0.
    """

    xy_p: float = 0.95
    z_p: float = 1.0
    xy_vel_p: float = 1.8
    xy_vel_i: float = 0.4
    xy_vel_d: float = 0.2
    z_vel_p: float = 4.0
    z_vel_i: float = 2.0
    z_vel_d: float = 0.0


@dataclass(frozen=True)
class Limits:
    """Saturations applied by the controller (PX4 MPC_* names, SI units).

    ``u_max`` is the maximum specific thrust (N/kg): PX4's SIH quadrotor hovers at 50 %
    thrust, so ``u_max = 2 g = 19.62``. ``u_min`` keeps the rotors from idling
    (MPC_THR_MIN 0.12 of u_max).
    """

    u_max: float = 2.0 * G
    u_min: float = 0.12 * 2.0 * G
    tilt_max_rad: float = math.radians(45.0)  # MPC_TILTMAX_AIR
    xy_vel_max: float = 12.0  # MPC_XY_VEL_MAX
    z_vel_max_up: float = 3.0  # MPC_Z_VEL_MAX_UP
    z_vel_max_dn: float = 1.5  # MPC_Z_VEL_MAX_DN


@dataclass(frozen=True)
class Setpoint:
    """One controller setpoint; ``None`` in an axis means "not controlled at this level".

    Mirrors SET_POSITION_TARGET_LOCAL_NED after its type_mask is applied: a position
    component drives the position loop, a velocity component is feed-forward (or the
    whole command when the position is absent), an acceleration component is feed-forward.
    """

    position: tuple[float | None, float | None, float | None] = (None, None, None)
    velocity: tuple[float | None, float | None, float | None] = (None, None, None)
    acceleration: tuple[float | None, float | None, float | None] = (None, None, None)
    yaw: float | None = None


@dataclass
class VehicleState:
    """The simulated airframe's true state."""

    position: Vec3 = ZERO
    velocity: Vec3 = ZERO
    acceleration: Vec3 = ZERO  # kinematic acceleration actually produced (after the lag)
    thrust: Vec3 = (0.0, 0.0, -G)  # specific thrust f = a_cmd - g (N/kg), after saturation
    yaw: float = 0.0
    on_ground: bool = True


@dataclass
class ControllerState:
    """Integrator and derivative memory of the velocity loop."""

    vel_int: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    prev_vel_err: Vec3 = ZERO

    def reset(self) -> None:
        self.vel_int = [0.0, 0.0, 0.0]
        self.prev_vel_err = ZERO


def limit_velocity(v: Vec3, lim: Limits) -> Vec3:
    """PX4's velocity constraints: horizontal magnitude, then up / down separately (NED)."""
    vx, vy, vz = v
    h = math.hypot(vx, vy)
    if h > lim.xy_vel_max > 0.0:
        k = lim.xy_vel_max / h
        vx, vy = vx * k, vy * k
    vz = min(max(vz, -lim.z_vel_max_up), lim.z_vel_max_dn)
    return (vx, vy, vz)


def saturate_thrust(a_cmd: Vec3, lim: Limits) -> Vec3:
    """Specific thrust ``f = a_cmd - g`` inside the thrust ball, vertical first (PX4 style).

    Returns the saturated ``f`` (NED, N/kg; ``f_z < 0`` pushes up).
    """
    fz = a_cmd[2] - G
    fz = min(max(fz, -lim.u_max), -lim.u_min)
    fx, fy = a_cmd[0], a_cmd[1]
    h = math.hypot(fx, fy)
    h_max = min(abs(fz) * math.tan(lim.tilt_max_rad), math.sqrt(max(lim.u_max**2 - fz * fz, 0.0)))
    if h > h_max:
        k = h_max / h if h > 0.0 else 0.0
        fx, fy = fx * k, fy * k
    return (fx, fy, fz)


def control(
    sp: Setpoint,
    state: VehicleState,
    ctrl: ControllerState,
    gains: ControllerGains,
    lim: Limits,
    dt: float,
) -> Vec3:
    """One step of the cascaded controller: returns the saturated specific thrust ``f``.

    The integrator is frozen (anti-windup) whenever the thrust saturates, as PX4 does.
    """
    kp = (gains.xy_p, gains.xy_p, gains.z_p)
    kv = (gains.xy_vel_p, gains.xy_vel_p, gains.z_vel_p)
    ki = (gains.xy_vel_i, gains.xy_vel_i, gains.z_vel_i)
    kd = (gains.xy_vel_d, gains.xy_vel_d, gains.z_vel_d)
    v_cmd = [0.0, 0.0, 0.0]
    vel_ctrl = [False, False, False]
    for i in range(3):
        p = sp.position[i]
        vff = sp.velocity[i]
        if p is not None:
            v_cmd[i] = (vff or 0.0) + kp[i] * (p - state.position[i])
            vel_ctrl[i] = True
        elif vff is not None:
            v_cmd[i] = vff
            vel_ctrl[i] = True
    vl = limit_velocity((v_cmd[0], v_cmd[1], v_cmd[2]), lim)
    err = sub(vl, state.velocity)
    a_cmd = [0.0, 0.0, 0.0]
    for i in range(3):
        aff = sp.acceleration[i] or 0.0
        if vel_ctrl[i]:
            d_err = (err[i] - ctrl.prev_vel_err[i]) / dt if dt > 0.0 else 0.0
            a_cmd[i] = aff + kv[i] * err[i] + ctrl.vel_int[i] + kd[i] * d_err
        else:
            a_cmd[i] = aff
    f = saturate_thrust((a_cmd[0], a_cmd[1], a_cmd[2]), lim)
    saturated = (
        abs((f[0] + 0.0) - a_cmd[0]) > 1e-6
        or abs(f[1] - a_cmd[1]) > 1e-6
        or abs(f[2] - (a_cmd[2] - G)) > 1e-6
    )
    if not saturated:
        for i in range(3):
            if vel_ctrl[i]:
                ctrl.vel_int[i] += ki[i] * err[i] * dt
    ctrl.prev_vel_err = err
    return f


def step(
    state: VehicleState,
    f_cmd: Vec3,
    tau_thrust: float,
    ext_acc: Vec3,
    dt: float,
    armed: bool,
) -> VehicleState:
    """Integrate the airframe ``dt`` forward (semi-implicit Euler) with ground contact.

    ``f_cmd`` reaches the airframe through a first-order lag ``tau_thrust``. ``ext_acc``
    is the wind's push (the vehicle's own drag is part of what the tuned controller
    absorbs, as PX4's hover-thrust estimate and integrators do). Disarmed, the rotors
    produce nothing and the vehicle rests on (or falls to) the ground.
    """
    if armed:
        alpha = dt / (tau_thrust + dt) if tau_thrust > 0.0 else 1.0
        thrust = add(state.thrust, scale(sub(f_cmd, state.thrust), alpha))
    else:
        thrust = (0.0, 0.0, -G)
    acc = add(add(thrust, GRAVITY_NED), ext_acc) if armed else GRAVITY_NED
    vel = add(state.velocity, scale(acc, dt))
    pos = add(state.position, scale(vel, dt))
    on_ground = False
    if pos[2] >= 0.0:
        # The ground holds the vehicle up: no penetration, no sinking, no sliding.
        pos = (state.position[0], state.position[1], 0.0)
        if vel[2] >= 0.0 or not armed:
            vel = ZERO
            acc = ZERO
            on_ground = True
    return VehicleState(
        position=pos,
        velocity=vel,
        acceleration=acc,
        thrust=thrust,
        yaw=state.yaw,
        on_ground=on_ground,
    )


@dataclass
class AutoGenerator:
    """Kinematic setpoint generator for PX4's autonomous modes (HOLD, TAKEOFF, LAND, RTL).

    Moves a reference ``(r_s, v_s)`` towards a target with speed limits, an acceleration
    limit and a proportional approach (``approach_gain`` 1/s) near the target, which is
    how PX4's trajectory generators slow into a waypoint. The controller then tracks
    the reference with feed-forward, exactly as it tracks an offboard setpoint.
    """

    position: Vec3 = ZERO
    velocity: Vec3 = ZERO
    smoothing_per_s: float = 3.0

    def reset(self, position: Vec3, velocity: Vec3) -> None:
        self.position = position
        self.velocity = velocity

    def step(
        self,
        target: Vec3,
        max_xy: float,
        max_up: float,
        max_dn: float,
        acc_xy: float,
        acc_z: float,
        approach_gain: float,
        dt: float,
    ) -> Setpoint:
        d = sub(target, self.position)
        dh = math.hypot(d[0], d[1])
        vh = min(max_xy, approach_gain * dh)
        vdx, vdy = (d[0] / dh * vh, d[1] / dh * vh) if dh > 1e-9 else (0.0, 0.0)
        vdz = min(max(approach_gain * d[2], -max_up), max_dn)
        # Velocity follows its demand exponentially (1/smoothing_per_s), capped by the
        # acceleration limit: the acceleration fades out instead of stopping dead, which
        # a vehicle with thrust lag would otherwise overshoot (PX4 limits jerk for this).
        ks = self.smoothing_per_s * dt
        dvx, dvy = (vdx - self.velocity[0]) * ks, (vdy - self.velocity[1]) * ks
        dvh = math.hypot(dvx, dvy)
        if dvh > acc_xy * dt:
            k = acc_xy * dt / dvh
            dvx, dvy = dvx * k, dvy * k
        dvz = min(max((vdz - self.velocity[2]) * ks, -acc_z * dt), acc_z * dt)
        self.velocity = (self.velocity[0] + dvx, self.velocity[1] + dvy, self.velocity[2] + dvz)
        self.position = add(self.position, scale(self.velocity, dt))
        accel = (dvx / dt, dvy / dt, dvz / dt) if dt > 0.0 else ZERO
        return Setpoint(position=self.position, velocity=self.velocity, acceleration=accel)


def attitude_from_thrust(f: Vec3, yaw: float) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad) of a body whose -z axis points along the thrust ``f``.

    Yaw is kept constant; roll and pitch follow from the thrust direction, which is how a
    multicopter's attitude is set by its position controller.
    """
    n = norm(f)
    if n < 1e-6:
        return (0.0, 0.0, yaw)
    zb = (-f[0] / n, -f[1] / n, -f[2] / n)  # body z (down) in NED
    xc = (math.cos(yaw), math.sin(yaw), 0.0)
    # y_b = z_b x x_c, normalised
    yb = (
        zb[1] * xc[2] - zb[2] * xc[1],
        zb[2] * xc[0] - zb[0] * xc[2],
        zb[0] * xc[1] - zb[1] * xc[0],
    )
    ny = norm(yb)
    if ny < 1e-6:
        return (0.0, 0.0, yaw)
    yb = scale(yb, 1.0 / ny)
    xb = (
        yb[1] * zb[2] - yb[2] * zb[1],
        yb[2] * zb[0] - yb[0] * zb[2],
        yb[0] * zb[1] - yb[1] * zb[0],
    )
    # R = [xb yb zb] (columns); ZYX Euler angles.
    pitch = -math.asin(max(-1.0, min(1.0, xb[2])))
    roll = math.atan2(yb[2], zb[2])
    yaw_out = math.atan2(xb[1], xb[0])
    return (roll, pitch, yaw_out)


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) for ZYX Euler angles, as MAVLink's ATTITUDE_QUATERNION / ODOMETRY want."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
