"""PX4 SIH's quadrotor as a rigid body (pure, no I/O): what the autopilot's motors push.

After PX4 v1.16 ``src/modules/simulation/simulator_sih/sih.cpp`` (``read_motors``,
``generate_force_and_torques``, ``equations_of_motion``) with the SIH_* defaults of
``sih_params.c``:

- each motor follows its command through a first-order lag ``SIH_T_TAU``;
- thrust ``T = SIH_T_MAX * sum(u)`` along body -z; roll / pitch moments from the rotor
  arms ``SIH_L_ROLL`` / ``SIH_L_PITCH``, yaw moment ``SIH_Q_MAX`` per rotor;
- first-order drag ``F = -SIH_KDV v`` (here relative to the air, so wind pushes the
  way drag does) and angular damping ``M = -SIH_KDW w``;
- forward-Euler velocity, trapezoidal position, body rates integrated on the attitude
  quaternion, rates clamped at 6 pi rad/s as SIH does.

SIH computes on an ellipsoidal Earth; over a survey's few hundred metres the local NED
frame is what matters, so this is flat-Earth NED with constant gravity.
Plain floats: at 250 Hz in one Python thread, numpy on 3-vectors costs more than it saves.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from onboard.constants import GRAVITY as G
from onboard.rotation import Quat, Vec3, quat_integrate, rotate


def _sih(default: float, unit: str, *, may_be_zero: bool = False) -> Any:
    """An SIH_* parameter's field: PX4's default, its unit, and whether 0 is allowed
    (drag and lag may vanish; a mass, an inertia or a rotor may not)."""
    return field(default=default, metadata={"unit": unit, "may_be_zero": may_be_zero})


@dataclass(frozen=True)
class Airframe:
    """SIH's airframe constants: each field is the SIH_* parameter of its name in capitals
    (``t_max``: ``SIH_T_MAX``), its default PX4 v1.16's (sih_params.c), SI units."""

    mass: float = _sih(1.0, "kg")
    ixx: float = _sih(0.025, "kg m^2")  # roll inertia
    iyy: float = _sih(0.025, "kg m^2")  # pitch inertia
    izz: float = _sih(0.030, "kg m^2")  # yaw inertia
    t_max: float = _sih(5.0, "N")  # one rotor's thrust at full command
    q_max: float = _sih(0.1, "N m")  # one rotor's yaw torque at full command
    l_roll: float = _sih(0.2, "m")  # the rotor arm for roll
    l_pitch: float = _sih(0.2, "m")  # the rotor arm for pitch
    kdv: float = _sih(1.0, "N s/m", may_be_zero=True)  # linear drag through the air
    kdw: float = _sih(0.025, "N m s/rad", may_be_zero=True)  # angular damping
    t_tau: float = _sih(0.05, "s", may_be_zero=True)  # the motors' time constant

    def __post_init__(self) -> None:
        for spec in fields(self):
            value = getattr(self, spec.name)
            zero_ok = spec.metadata["may_be_zero"]
            if not (math.isfinite(value) and (value >= 0.0 if zero_ok else value > 0.0)):
                bound = ">= 0" if zero_ok else "> 0"
                raise ValueError(
                    f"Airframe.{spec.name} must be a finite number {bound} "
                    f"{spec.metadata['unit']}, got {value}"
                )
        if 4.0 * self.t_max <= self.mass * G:
            raise ValueError(
                f"Airframe: 4 x SIH_T_MAX = {4 * self.t_max} N cannot lift SIH_MASS {self.mass} kg"
            )

    @classmethod
    def from_params(cls, params: Mapping[str, float]) -> Airframe:
        """From a PX4 parameter table (missing SIH_* take SIH's defaults)."""
        defaults = asdict(cls())
        return cls(**{k: float(params.get(sih_param(k), v)) for k, v in defaults.items()})

    @property
    def hover_thrust(self) -> float:
        """Normalised collective thrust that hovers: what PX4's hover-thrust estimator
        converges to (``mass g / (4 T_MAX)``, 0.49 for SIH's defaults)."""
        return self.mass * G / (4.0 * self.t_max)


def sih_param(field_name: str) -> str:
    """The PX4 parameter an :class:`Airframe` field stands for."""
    return f"SIH_{field_name.upper()}"


# SIH_* parameters and PX4 v1.16 defaults (sih_params.c), SI units: the Airframe's.
SIH_DEFAULTS: dict[str, float] = {sih_param(k): v for k, v in asdict(Airframe()).items()}


@dataclass
class RigidBody:
    """The airframe's true state, NED / body FRD; ``motors`` are the four rotor outputs."""

    position: Vec3 = (0.0, 0.0, 0.0)
    velocity: Vec3 = (0.0, 0.0, 0.0)
    acceleration: Vec3 = (0.0, 0.0, 0.0)  # kinematic, of the last step
    q: Quat = (1.0, 0.0, 0.0, 0.0)  # body to NED
    rates: Vec3 = (0.0, 0.0, 0.0)  # body angular velocity (rad/s)
    angular_accel: Vec3 = (0.0, 0.0, 0.0)
    motors: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    on_ground: bool = True
    thrust_ned: Vec3 = (0.0, 0.0, 0.0)  # rotor thrust per unit mass (N/kg), last step


def _motor_lag(body: RigidBody, frame: Airframe, u_cmd: tuple[float, ...], dt: float) -> None:
    k = 1.0 if frame.t_tau <= dt else dt / frame.t_tau
    m = body.motors
    for i in range(4):
        c = min(max(u_cmd[i], 0.0), 1.0)
        m[i] += k * (c - m[i])


def _forces_and_moments(body: RigidBody, frame: Airframe, wind: Vec3) -> tuple[Vec3, Vec3]:
    """Specific force (NED, incl. gravity) and body moments, as SIH's quadrotor makes them."""
    u0, u1, u2, u3 = body.motors
    thrust_b = (0.0, 0.0, -frame.t_max * (u0 + u1 + u2 + u3))
    lt = frame.t_max
    moment = (
        frame.l_roll * lt * (-u0 + u1 + u2 - u3) - frame.kdw * body.rates[0],
        frame.l_pitch * lt * (u0 - u1 + u2 - u3) - frame.kdw * body.rates[1],
        frame.q_max * (u0 + u1 - u2 - u3) - frame.kdw * body.rates[2],
    )
    t = rotate(body.q, thrust_b)
    inv_m = 1.0 / frame.mass
    body.thrust_ned = (t[0] * inv_m, t[1] * inv_m, t[2] * inv_m)
    v = body.velocity
    kd = frame.kdv * inv_m
    acc = (
        t[0] * inv_m - kd * (v[0] - wind[0]),
        t[1] * inv_m - kd * (v[1] - wind[1]),
        t[2] * inv_m - kd * (v[2] - wind[2]) + G,
    )
    return acc, moment


def _rotational(body: RigidBody, frame: Airframe, moment: Vec3, dt: float) -> None:
    wx, wy, wz = body.rates
    ix, iy, iz = frame.ixx, frame.iyy, frame.izz
    # Euler's equations for a diagonal inertia: I w' = M - w x (I w)
    ax = (moment[0] - (wy * iz * wz - wz * iy * wy)) / ix
    ay = (moment[1] - (wz * ix * wx - wx * iz * wz)) / iy
    az = (moment[2] - (wx * iy * wy - wy * ix * wx)) / iz
    body.q = quat_integrate(body.q, body.rates, dt)
    lim = 6.0 * math.pi
    body.rates = (
        min(max(wx + ax * dt, -lim), lim),
        min(max(wy + ay * dt, -lim), lim),
        min(max(wz + az * dt, -lim), lim),
    )
    body.angular_accel = (ax, ay, az)


def step_airframe(
    body: RigidBody,
    frame: Airframe,
    u_cmd: tuple[float, ...],
    dt: float,
    wind: Vec3 = (0.0, 0.0, 0.0),
) -> None:
    """Advance ``body`` by ``dt`` under motor commands ``u_cmd`` (4 values in [0, 1]).

    The ground (z = 0) holds the vehicle as SIH's fake ground does: no penetration, no
    sliding, attitude kept level while resting.
    """
    _motor_lag(body, frame, u_cmd, dt)
    acc, moment = _forces_and_moments(body, frame, wind)
    resting = body.on_ground and acc[2] >= 0.0
    if resting:
        body.velocity = body.acceleration = (0.0, 0.0, 0.0)
        body.rates = body.angular_accel = (0.0, 0.0, 0.0)
        return
    _rotational(body, frame, moment, dt)
    v0 = body.velocity
    v1 = (v0[0] + acc[0] * dt, v0[1] + acc[1] * dt, v0[2] + acc[2] * dt)
    p = body.position
    p1 = (
        p[0] + 0.5 * (v0[0] + v1[0]) * dt,
        p[1] + 0.5 * (v0[1] + v1[1]) * dt,
        p[2] + 0.5 * (v0[2] + v1[2]) * dt,
    )
    body.acceleration = acc
    body.on_ground = False
    if p1[2] >= 0.0 and v1[2] >= 0.0:
        # Touch-down: the ground stops the vehicle within the step (SIH does the same).
        p1, v1 = (p[0], p[1], 0.0), (0.0, 0.0, 0.0)
        body.acceleration = (0.0, 0.0, 0.0)
        body.on_ground = True
        body.rates = (0.0, 0.0, 0.0)
        body.q = level(body.q)
    body.position, body.velocity = p1, v1


def level(q: Quat) -> Quat:
    """``q`` with roll and pitch removed (yaw kept): the attitude resting on flat ground."""
    w, x, y, z = q
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0))
