"""Predict what PX4 will fly from the setpoint stream the daemon would send (pure, numpy).

The same cascade as the simulator, reduced per axis to its linear skeleton at the
setpoint rate, keeping the one non-linearity that shapes survey flight, PX4's tilt limit:

- position P (``MPC_XY_P`` / ``MPC_Z_P``) plus velocity feed-forward, the horizontal
  speed norm limited to ``MPC_XY_VEL_MAX``;
- velocity PID (``MPC_*_VEL_{P,I,D}_ACC``, D on the velocity derivative low-passed at
  ``MPC_VELD_LP``) plus the acceleration feed-forward: the commanded acceleration;
- the horizontal command clipped to ``g tan(MPC_TILTMAX_AIR)`` with PX4's tracking
  anti-windup (gain ``2 / MPC_XY_VEL_P_ACC``);
- attitude as a first-order loop of gain ``MC_PITCH_P`` from commanded to produced
  thrust acceleration, the rate loop inside it a second-order lag from SIH's pitch
  inertia, arm and rotor thrust (``SIH_IYY``, ``SIH_L_PITCH``, ``SIH_T_MAX``), the rate
  gain ``MC_PITCHRATE_P`` and the motor lag ``SIH_T_TAU``, discretised exactly (zero-order
  hold over one setpoint period);
- the airframe ``v' = a_thrust - (SIH_KDV / SIH_MASS) v``, exact over the period.

Vertical thrust is taken as exact hover plus the z loop (no thrust saturation, and the hover
thrust known, where PX4 and the simulator estimate it: :mod:`onboard.sim.hover_thrust`):
surveys fly level. One Python loop over the setpoints with scalar arithmetic: a 2,000 s flight
(100,000 setpoints) takes about a second; see tests/test_sim_predict.py for the agreement
with the full simulator.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from onboard.constants import GRAVITY as G
from onboard.sim.airframe import SIH_DEFAULTS
from onboard.sim.px4_control import CONTROL_DEFAULTS

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Prediction:
    """Predicted flown positions and velocities (NED) at the setpoint times."""

    t: Array
    position: Array  # (N, 3)
    velocity: Array  # (N, 3)

    def error(self, setpoint_position: Array) -> Array:
        """Distance vehicle to setpoint at each instant (m), 3-D."""
        diff = self.position - np.asarray(setpoint_position, dtype=np.float64)
        return np.asarray(np.linalg.norm(diff, axis=1), dtype=np.float64)


def _p(params: Mapping[str, float], name: str) -> float:
    if name in params:
        return float(params[name])
    return float(CONTROL_DEFAULTS.get(name, SIH_DEFAULTS.get(name, math.nan)))


def _inner_zoh(params: Mapping[str, float], dt: float) -> tuple[Array, Array]:
    """Exact discretisation of commanded -> produced thrust acceleration (one axis).

    States (a, j, jd): produced acceleration, its rate, and that rate's rate. The
    attitude loop asks ``j_sp = MC_PITCH_P (a_cmd - a)``; the rate loop closes with the
    torque authority ``b = K P (4 L T_MAX / sqrt 2) / I`` through the motor lag tau:
    ``tau jd' = -jd + b (j_sp - j) - ...`` written as ``j'' = (b (j_sp - j) - j') / tau``.
    """
    k_att = _p(params, "MC_PITCH_P")
    kr = _p(params, "MC_PITCHRATE_P") * _p(params, "MC_PITCHRATE_K")
    torque_gain = 4.0 * _p(params, "SIH_L_PITCH") * _p(params, "SIH_T_MAX") / math.sqrt(2.0)
    b = kr * torque_gain / _p(params, "SIH_IYY")
    tau = max(_p(params, "SIH_T_TAU"), 1e-3)
    a = np.array(
        [
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [-b * k_att / tau, -b / tau, -1.0 / tau],
        ]
    )
    bvec = np.array([[0.0], [0.0], [b * k_att / tau]])
    m = np.zeros((4, 4))
    m[:3, :3], m[:3, 3:] = a * dt, bvec * dt
    e = expm(m)
    return e[:3, :3], e[:3, 3]


@dataclass
class _Axis:
    """One axis' controller and airframe state."""

    p: float
    v: float = 0.0
    integ: float = 0.0
    vdot: float = 0.0
    a: float = 0.0
    j: float = 0.0
    jd: float = 0.0


def predict_flight(
    t: Array,
    position: Array,
    velocity: Array,
    acceleration: Array,
    params: Mapping[str, float] | None = None,
    start_position: Array | None = None,
) -> Prediction:
    """Flown positions / velocities for setpoints at times ``t`` (uniform, e.g. 50 Hz).

    ``position``, ``velocity``, ``acceleration`` are (N, 3) NED arrays as the streamer
    sends them; the vehicle starts hovering still at ``start_position`` (default: the
    first setpoint).
    """
    t = np.asarray(t, dtype=float)
    sp_p, sp_v, sp_a = (np.asarray(x, dtype=float) for x in (position, velocity, acceleration))
    n = len(t)
    if n < 2 or any(x.shape != (n, 3) for x in (sp_p, sp_v, sp_a)):
        raise ValueError("predict_flight: t (N,) and position/velocity/acceleration (N, 3)")
    dt = float(np.median(np.diff(t)))
    if not (dt > 0.0 and np.allclose(np.diff(t), dt, rtol=0.05, atol=1e-4)):
        raise ValueError("predict_flight: setpoint times must be uniform and increasing")
    prm = dict(params or {})
    start = sp_p[0] if start_position is None else np.asarray(start_position, dtype=float)
    axes = [_Axis(p=float(start[i])) for i in range(3)]
    out_p, out_v = np.empty((n, 3)), np.empty((n, 3))
    _run(axes, sp_p.tolist(), sp_v.tolist(), sp_a.tolist(), prm, dt, out_p, out_v)
    return Prediction(t, out_p, out_v)


def _gains(prm: Mapping[str, float], dt: float) -> dict[str, float]:
    k = _p(prm, "SIH_KDV") / _p(prm, "SIH_MASS")
    tau_d = 1.0 / (2.0 * math.pi * _p(prm, "MPC_VELD_LP"))
    return {
        "kp_xy": _p(prm, "MPC_XY_P"),
        "kp_z": _p(prm, "MPC_Z_P"),
        "kv_xy": _p(prm, "MPC_XY_VEL_P_ACC"),
        "ki_xy": _p(prm, "MPC_XY_VEL_I_ACC"),
        "kd_xy": _p(prm, "MPC_XY_VEL_D_ACC"),
        "kv_z": _p(prm, "MPC_Z_VEL_P_ACC"),
        "ki_z": _p(prm, "MPC_Z_VEL_I_ACC"),
        "kd_z": _p(prm, "MPC_Z_VEL_D_ACC"),
        "v_xy_max": _p(prm, "MPC_XY_VEL_MAX"),
        "v_up": _p(prm, "MPC_Z_VEL_MAX_UP"),
        "v_dn": _p(prm, "MPC_Z_VEL_MAX_DN"),
        "a_xy_max": G * math.tan(math.radians(_p(prm, "MPC_TILTMAX_AIR"))),
        "ev": math.exp(-k * dt),
        "k": k,
        "alpha_d": dt / (tau_d + dt),
    }


def _commands(
    ax: list[_Axis],
    sp_p: Sequence[float],
    sp_v: Sequence[float],
    sp_a: Sequence[float],
    g: dict[str, float],
) -> tuple[list[float], list[float]]:
    """Commanded acceleration (tilt-limited) and velocity error per axis, with ARW."""
    kp = (g["kp_xy"], g["kp_xy"], g["kp_z"])
    vsp = [sp_v[i] + kp[i] * (sp_p[i] - ax[i].p) for i in range(3)]
    h = math.hypot(vsp[0], vsp[1])
    if h > g["v_xy_max"]:
        vsp[0], vsp[1] = vsp[0] * g["v_xy_max"] / h, vsp[1] * g["v_xy_max"] / h
    vsp[2] = min(max(vsp[2], -g["v_up"]), g["v_dn"])
    kv, kd = (g["kv_xy"], g["kv_xy"], g["kv_z"]), (g["kd_xy"], g["kd_xy"], g["kd_z"])
    err = [vsp[i] - ax[i].v for i in range(3)]
    acc = [sp_a[i] + kv[i] * err[i] + ax[i].integ - kd[i] * ax[i].vdot for i in range(3)]
    ah = math.hypot(acc[0], acc[1])
    if ah > g["a_xy_max"]:
        s = g["a_xy_max"] / ah
        arw = 2.0 / g["kv_xy"]
        for i in (0, 1):
            produced = acc[i] * s
            err[i] -= arw * (acc[i] - produced)
            acc[i] = produced
    return acc, err


def _run(
    ax: list[_Axis],
    sp_p: list[list[float]],
    sp_v: list[list[float]],
    sp_a: list[list[float]],
    prm: Mapping[str, float],
    dt: float,
    out_p: Array,
    out_v: Array,
) -> None:
    g = _gains(prm, dt)
    ad, bd = _inner_zoh(prm, dt)
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = ad.ravel().tolist()
    b0, b1, b2 = bd.tolist()
    ki = (g["ki_xy"], g["ki_xy"], g["ki_z"])
    ev, k, alpha = g["ev"], g["k"], g["alpha_d"]
    ez = math.exp(-dt / max(_p(prm, "SIH_T_TAU"), 1e-3))  # collective: the motor lag only
    for n in range(len(sp_p)):
        acc, err = _commands(ax, sp_p[n], sp_v[n], sp_a[n], g)
        for i in range(3):
            s = ax[i]
            out_p[n, i], out_v[n, i] = s.p, s.v  # the state when setpoint n arrives
            v0 = s.v
            # airframe over dt with the produced acceleration held: exact for linear drag
            if k > 0.0:
                v1 = s.a / k + (v0 - s.a / k) * ev
                s.p += s.a / k * dt + (v0 - s.a / k) * (1.0 - ev) / k
            else:
                v1 = v0 + s.a * dt
                s.p += 0.5 * (v0 + v1) * dt
            s.v = v1
            s.vdot += alpha * ((v1 - v0) / dt - s.vdot)
            s.integ += ki[i] * err[i] * dt
            if i == 2:
                s.a = acc[2] + (s.a - acc[2]) * ez
                continue
            a, j, jd = s.a, s.j, s.jd
            s.a = a00 * a + a01 * j + a02 * jd + b0 * acc[i]
            s.j = a10 * a + a11 * j + a12 * jd + b1 * acc[i]
            s.jd = a20 * a + a21 * j + a22 * jd + b2 * acc[i]
