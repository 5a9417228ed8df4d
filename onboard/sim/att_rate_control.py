"""PX4 v1.16's attitude and rate controllers and the quad-X allocation (pure).

Sources: ``mc_att_control/AttitudeControl/AttitudeControl.cpp`` (reduced attitude:
tilt first, yaw weighted by ``MC_YAW_WEIGHT``; the yaw gain divided by that weight as
``setProportionalGain`` does), ``lib/rate_control/rate_control.cpp`` (PID on body rates,
D on the angular acceleration low-passed at ``IMU_DGYRO_CUTOFF``, integrator with the
i-factor and ``MC_*_INT_LIM``), ``ControlAllocationPseudoInverse.cpp`` (pseudo-inverse
of the SIH quad-X effectiveness, normalised: roll/pitch 1/sqrt(2) per motor, yaw 1,
thrust 1) with ``ControlAllocationSequentialDesaturation.cpp`` (the multicopter's
desaturation, airmode off; motors clipped to [0, 1]).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from onboard.rotation import Quat, Vec3, conj, dcm_z, from_two_vectors, mul
from onboard.sim.px4_control import CONTROL_DEFAULTS, _lp_alpha

_R = 1.0 / math.sqrt(2.0)
# Motor order of airframe 10040 (CA_ROTOR0..3 at (1,1), (-1,-1), (1,-1), (-1,1), KM +-0.05).
_ROLL = (-_R, _R, _R, -_R)
_PITCH = (_R, -_R, _R, -_R)
_YAW = (1.0, 1.0, -1.0, -1.0)


def _param(params: Mapping[str, float], name: str) -> float:
    return float(params.get(name, CONTROL_DEFAULTS[name]))


def attitude_control(q: Quat, qd: Quat, params: Mapping[str, float]) -> Vec3:
    """Body-rate setpoint (rad/s) that turns attitude ``q`` towards ``qd``."""
    e_z, e_z_d = dcm_z(q), dcm_z(qd)
    qd_red = from_two_vectors(e_z, e_z_d)
    opposite = abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5
    qd_red = qd if opposite else mul(qd_red, q)
    dyaw = mul(conj(qd_red), qd)
    if dyaw[0] < 0.0:
        dyaw = (-dyaw[0], -dyaw[1], -dyaw[2], -dyaw[3])
    yaw_w = min(max(_param(params, "MC_YAW_WEIGHT"), 0.0), 1.0)
    cw = math.cos(yaw_w * math.acos(min(max(dyaw[0], -1.0), 1.0)))
    sw = math.sin(yaw_w * math.asin(min(max(dyaw[3], -1.0), 1.0)))
    qd_w = mul(qd_red, (cw, 0.0, 0.0, sw))
    qe = mul(conj(q), qd_w)
    sign = 1.0 if qe[0] >= 0.0 else -1.0
    k_yaw = _param(params, "MC_YAW_P") / yaw_w if yaw_w > 1e-4 else _param(params, "MC_YAW_P")
    gains = (_param(params, "MC_ROLL_P"), _param(params, "MC_PITCH_P"), k_yaw)
    limits = (
        math.radians(_param(params, "MC_ROLLRATE_MAX")),
        math.radians(_param(params, "MC_PITCHRATE_MAX")),
        math.radians(_param(params, "MC_YAWRATE_MAX")),
    )
    out = []
    for i in range(3):
        r = 2.0 * sign * qe[i + 1] * gains[i]
        out.append(min(max(r, -limits[i]), limits[i]))
    return (out[0], out[1], out[2])


_AXES = (
    ("MC_ROLLRATE_P", "MC_ROLLRATE_I", "MC_ROLLRATE_D", "MC_ROLLRATE_K", "MC_RR_INT_LIM"),
    ("MC_PITCHRATE_P", "MC_PITCHRATE_I", "MC_PITCHRATE_D", "MC_PITCHRATE_K", "MC_PR_INT_LIM"),
    ("MC_YAWRATE_P", "MC_YAWRATE_I", "MC_YAWRATE_D", "MC_YAWRATE_K", "MC_YR_INT_LIM"),
)


@dataclass
class RateControl:
    """PX4's rate PID with its integrator and the filtered angular acceleration."""

    params: Mapping[str, float]
    rate_int: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    ang_acc: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def reset(self) -> None:
        self.rate_int = [0.0, 0.0, 0.0]
        self.ang_acc = [0.0, 0.0, 0.0]

    def update(
        self, rates: Vec3, rate_sp: Vec3, ang_acc_raw: Vec3, dt: float, landed: bool
    ) -> Vec3:
        a = _lp_alpha(dt, _param(self.params, "IMU_DGYRO_CUTOFF"))
        torque = []
        for i, names in enumerate(_AXES):
            kp, ki, kd, kk, lim = (_param(self.params, n) for n in names)
            self.ang_acc[i] += a * (ang_acc_raw[i] - self.ang_acc[i])
            err = rate_sp[i] - rates[i]
            torque.append(kk * (kp * err - kd * self.ang_acc[i]) + self.rate_int[i])
            if not landed:
                f = err / math.radians(400.0)
                f = max(0.0, 1.0 - f * f)
                self.rate_int[i] = min(max(self.rate_int[i] + f * kk * ki * err * dt, -lim), lim)
        return (torque[0], torque[1], torque[2])


_THRUST_Z = (-1.0, -1.0, -1.0, -1.0)  # the normalised collective-thrust column (thrust is -z)
_MINIMUM_YAW_MARGIN = 0.15  # ControlAllocationSequentialDesaturation.hpp


def _desaturation_gain(u: list[float], v: tuple[float, ...], u_max: float) -> float:
    """``computeDesaturationGain``: the shift along ``v`` that best unsaturates ``u``."""
    k_min = k_max = 0.0
    for i in range(4):
        if abs(v[i]) < 0.2:
            continue
        for bound in (0.0, u_max):
            if (bound == 0.0 and u[i] < 0.0) or (bound == u_max and u[i] > u_max):
                k = (bound - u[i]) / v[i]
                k_min, k_max = min(k_min, k), max(k_max, k)
    return k_min + k_max


def _desaturate(
    u: list[float], v: tuple[float, ...], increase_only: bool = False, u_max: float = 1.0
) -> None:
    """``desaturateActuators``: one full shift along ``v``, then half of what is left."""
    gain = _desaturation_gain(u, v, u_max)
    if increase_only and gain < 0.0:
        return
    for i in range(4):
        u[i] += gain * v[i]
    gain = 0.5 * _desaturation_gain(u, v, u_max)
    for i in range(4):
        u[i] += gain * v[i]


def allocate(thrust: float, torque: Vec3) -> tuple[float, float, float, float]:
    """Motor outputs in [0, 1] for a collective thrust and a normalised torque.

    PX4's multicopter allocation (``ControlAllocationSequentialDesaturation``,
    ``mixAirmodeDisabled`` for ``MC_AIRMODE`` 0): roll and pitch are mixed with the
    thrust, a saturated motor first lowers the collective thrust (never raises it), then
    gives up roll, then pitch; yaw is added last and gives way first (with 15 % headroom
    above full thrust), and the thrust is lowered once more; then the outputs are clipped.
    Near full thrust (a hard climb) this keeps the attitude under control at the cost of
    thrust, where plain clipping would distort the torque.
    """
    u = [thrust + _ROLL[i] * torque[0] + _PITCH[i] * torque[1] for i in range(4)]
    _desaturate(u, _THRUST_Z, increase_only=True)
    _desaturate(u, _ROLL)
    _desaturate(u, _PITCH)
    for i in range(4):
        u[i] += _YAW[i] * torque[2]
    _desaturate(u, _YAW, u_max=1.0 + _MINIMUM_YAW_MARGIN)
    _desaturate(u, _THRUST_Z, increase_only=True)
    out = [min(max(x, 0.0), 1.0) for x in u]
    return (out[0], out[1], out[2], out[3])
