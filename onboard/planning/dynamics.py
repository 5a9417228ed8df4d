"""The airframe every solver plans for: a point mass with linear drag, and its thrust set.

Dynamics (NED, per unit mass): ``r' = v``, ``v' = u + g - k v`` with ``k`` the linear drag per
unit mass (1/s; PX4 SIH: ``SIH_KDV / SIH_MASS`` = 1.0). Over a piece of duration ``h`` with
constant thrust the thrust acceleration ``a = u + g`` is constant and the solution is exact:

    v(h) = e v0 + phi1 a,        r(h) = r0 + phi1 v0 + phi2 a,
    e = exp(-k h),  phi1 = (1 - e) / k,  phi2 = (h - phi1) / k,

which at ``k = 0`` is exactly ``v0 + h a`` and ``r0 + h v0 + h^2/2 a``. The knot equations are
linear in the knot states and the thrusts for a fixed ``h``, so the fixed-step SOCP stays a
SOCP. :func:`piece_factors` is the one place these numbers are computed (numpy and CasADi
alike); the verifier integrates the ODE on its own instead.

Why the velocity bounds checked at the knots hold between them: along a piece
``v(t) = v_inf + (v0 - v_inf) e^{-k t}`` with ``v_inf = a / k``, so the velocity moves on the
straight segment from ``v0`` towards ``v_inf``, monotonically, and stops at ``v(h)`` on that
segment (at ``k = 0`` it is linear in ``t``: the same segment). Every velocity between two
knots is therefore a convex combination of the two knot velocities, and any convex bound
(per-axis box, horizontal-speed norm, the vertical rates) that holds at both knots holds on
the whole piece.

The thrust set is convex too: the ball ``|u| <= u_max``, PX4's tilt cone
``|u_xy| <= tan(tilt_max) (-u_z)`` (MPC_TILTMAX_AIR) and optionally ``-u_z >= min_thrust_up``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from onboard.planning.problem import FloatArray, PlanningProblem

if TYPE_CHECKING:
    from collections.abc import Callable

# Below this k h the closed form loses digits to cancellation; the Taylor series (to x^4)
# is exact to ~x^5 / 720 there, far below double precision.
_SERIES_BELOW = 1e-3


def piece_factors(
    k: Any,
    h: Any,
    *,
    exp: Callable[[Any], Any] = np.exp,
    where: Callable[[Any, Any, Any], Any] = np.where,
) -> tuple[Any, Any, Any]:
    """``(e, phi1, phi2)`` of the module docstring for drag ``k`` and piece lengths ``h``.

    Works on floats, numpy arrays and CasADi expressions (pass ``exp=ca.exp,
    where=ca.if_else``). Both branches are finite everywhere (the closed form divides by
    ``k`` only where ``k h`` is not small), so a non-short-circuit ``where`` is safe, and
    ``k = 0`` gives exactly ``(1, h, h^2 / 2)``.
    """
    x = k * h
    small = x < _SERIES_BELOW
    safe_k = where(small, 1.0, k)
    decay = exp(-x)
    exact1 = (1.0 - decay) / safe_k
    phi1 = where(
        small, h * (1.0 + x * (-1.0 / 2 + x * (1.0 / 6 + x * (-1.0 / 24 + x / 120)))), exact1
    )
    phi2 = where(
        small,
        h * h * (1.0 / 2 + x * (-1.0 / 6 + x * (1.0 / 24 + x * (-1.0 / 120 + x / 720)))),
        (h - exact1) / safe_k,
    )
    return decay, phi1, phi2


def propagate(
    k: float, h: FloatArray, r0: FloatArray, v0: FloatArray, accel: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Knot positions and velocities ``(M + 1, 3)`` of pieces ``h`` with thrust acc. ``accel``."""
    h = np.asarray(h, dtype=float).reshape(-1)
    accel = np.asarray(accel, dtype=float).reshape(-1, 3)
    m = h.shape[0]
    if k == 0.0:  # today's equations, vectorised
        knot_v = v0 + np.concatenate((np.zeros((1, 3)), np.cumsum(accel * h[:, None], axis=0)))
        step = knot_v[:-1] * h[:, None] + 0.5 * accel * h[:, None] ** 2
        knot_r = r0 + np.concatenate((np.zeros((1, 3)), np.cumsum(step, axis=0)))
        return knot_r, knot_v
    decay, phi1, phi2 = piece_factors(k, h)
    knot_r = np.empty((m + 1, 3))
    knot_v = np.empty((m + 1, 3))
    knot_r[0], knot_v[0] = r0, v0
    dv = phi1[:, None] * accel
    dr = phi2[:, None] * accel
    r = np.asarray(r0, dtype=float).copy()
    v = np.asarray(v0, dtype=float).copy()
    for i in range(m):
        r = r + phi1[i] * v + dr[i]
        v = decay[i] * v + dv[i]
        knot_r[i + 1] = r
        knot_v[i + 1] = v
    return knot_r, knot_v


def leg_end_map(k: float, h: FloatArray) -> tuple[float, float, FloatArray, FloatArray]:
    """How a leg's end state depends on its start velocity and its pieces' thrusts.

    ``r_end = r0 + rho v0 + pos_coeff @ a`` and ``v_end = decay v0 + vel_coeff @ a`` (per axis,
    ``a`` the pieces' thrust accelerations). Returns ``(rho, decay, pos_coeff, vel_coeff)``.
    """
    h = np.asarray(h, dtype=float).reshape(-1)
    e, p1, p2 = piece_factors(k, h)
    n = h.shape[0]
    pos = np.empty(n)
    vel = np.empty(n)
    # walk backwards: what a unit velocity at the start of piece j adds to the end position
    # (to_r) and to the end velocity (to_v)
    to_r, to_v = 0.0, 1.0
    for j in range(n - 1, -1, -1):
        pos[j] = float(p2[j]) + to_r * float(p1[j])
        vel[j] = to_v * float(p1[j])
        to_r = float(p1[j]) + to_r * float(e[j])
        to_v = to_v * float(e[j])
    return to_r, to_v, pos, vel


def tilt_tangent(problem: PlanningProblem) -> float | None:
    """``tan(tilt_max)``, or None without a tilt limit."""
    if problem.tilt_max_deg is None:
        return None
    return math.tan(math.radians(problem.tilt_max_deg))


@dataclass(frozen=True)
class ThrustBall:
    """``|u| <= u_max`` (``|u| = u_max`` with ``sphere``: the seed paper's Pontryagin boundary
    control), optionally ``-u_z >= min_thrust_up`` and PX4's tilt cone
    ``|u_xy| <= tan_tilt (-u_z)``: what the rotors can do."""

    u_max: float
    min_thrust_up: float = 0.0
    tan_tilt: float | None = None
    sphere: bool = False

    @classmethod
    def of(cls, problem: PlanningProblem, *, sphere: bool = False) -> ThrustBall:
        """The problem's own thrust set."""
        return cls(problem.u_max, problem.min_thrust_up, tilt_tangent(problem), sphere)

    def clip(self, thrust: FloatArray, gravity: FloatArray) -> FloatArray:
        """Pull thrusts back into the set: the tilt cone, then the ball, then min-up.

        Used on the small corrections of a re-shoot, where a radial pull-back is all it takes
        (the sphere is clipped as its ball: a re-shoot never needs to push thrust outwards).
        """
        del gravity  # the ball is centred on zero thrust
        out = np.array(thrust, dtype=float, copy=True).reshape(-1, 3)
        if self.tan_tilt is not None:
            up = np.maximum(-out[:, 2], 0.0)
            xy = np.linalg.norm(out[:, :2], axis=1)
            allowed = self.tan_tilt * up
            over = xy > allowed
            out[over, :2] *= (allowed[over] / xy[over])[:, None]
        norm = np.linalg.norm(out, axis=1)
        over = norm > self.u_max
        out[over] *= (self.u_max / norm[over])[:, None]
        if self.min_thrust_up > 0.0:
            out[:, 2] = np.minimum(out[:, 2], -self.min_thrust_up)
        return out


@dataclass(frozen=True)
class AccelerationBox:
    """Kinematic acceleration ``a = u + g`` limited per axis: ``|a_i| <= half_width[i]``.

    The box is centred on hover (gravity compensated), so ``u = a - g``: the thrust set of the
    bang-singular-bang baseline.
    """

    half_width: FloatArray

    def clip(self, thrust: FloatArray, gravity: FloatArray) -> FloatArray:
        """Thrusts clipped into the box, per axis."""
        half = np.asarray(self.half_width, dtype=float)
        g = np.asarray(gravity, dtype=float)
        out: FloatArray = np.clip(np.asarray(thrust, dtype=float), -half - g, half - g)
        return out


ThrustSet = ThrustBall | AccelerationBox


def in_thrust_set(
    problem: PlanningProblem, thrust: FloatArray, rtol: float = 0.0
) -> NDArray[np.bool_]:
    """Per row of ``thrust`` (n, 3): inside the ball, the tilt cone and the min-up bound."""
    u = np.asarray(thrust, dtype=float).reshape(-1, 3)
    ok = np.linalg.norm(u, axis=1) <= problem.u_max * (1.0 + rtol)
    tan_tilt = tilt_tangent(problem)
    if tan_tilt is not None:
        ok &= np.linalg.norm(u[:, :2], axis=1) <= tan_tilt * (-u[:, 2]) * (1.0 + rtol) + 1e-12
    if problem.min_thrust_up > 0.0:
        ok &= -u[:, 2] >= problem.min_thrust_up * (1.0 - rtol)
    result: NDArray[np.bool_] = ok
    return result


def line_acceleration(problem: PlanningProblem, directions: FloatArray) -> FloatArray:
    """Largest ``a`` with ``±a d - g`` in the thrust set, for each unit direction (n, 3).

    The ball has a closed form; the tilt cone and the min-up bound cut the interval further,
    found by a vectorised bisection (the set of feasible ``a`` is an interval from 0, being
    a convex set cut by a line through hover).
    """
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    g = np.asarray(problem.gravity, dtype=float)
    dg = np.abs(d @ g)
    a = -dg + np.sqrt(dg * dg + problem.u_max**2 - float(g @ g))
    if problem.min_thrust_up > 0.0:
        dz = np.abs(d[:, 2])
        with np.errstate(divide="ignore"):
            cap = np.where(dz > 1e-12, (float(g[2]) - problem.min_thrust_up) / dz, np.inf)
        a = np.minimum(a, cap)
    tan_tilt = tilt_tangent(problem)
    if tan_tilt is not None:

        def fits(x: FloatArray) -> FloatArray:
            ok = np.ones(x.shape, dtype=bool)
            for sign in (1.0, -1.0):
                u = sign * x[:, None] * d - g
                ok &= np.linalg.norm(u[:, :2], axis=1) <= tan_tilt * (-u[:, 2])
            return ok

        full = fits(a)
        lo = np.where(full, a, 0.0)
        hi = a.copy()
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            good = fits(mid)
            lo = np.where(good, mid, lo)
            hi = np.where(good, hi, mid)
        a = lo
    result: FloatArray = np.maximum(a, 1e-6)
    return result


def line_speed_cap(problem: PlanningProblem, direction: FloatArray) -> float:
    """Largest speed along the unit ``direction`` inside the velocity box and the xy norm."""
    d = np.asarray(direction, dtype=float)
    bounds = np.where(d >= 0.0, problem.velocity_upper, -problem.velocity_lower)
    along = np.abs(d)
    moving = along > 1e-12
    if not np.any(moving):
        return math.inf
    cap = float(np.min(bounds[moving] / along[moving]))
    horizontal = math.hypot(float(d[0]), float(d[1]))
    if problem.v_max_horizontal is not None and horizontal > 1e-12:
        cap = min(cap, problem.v_max_horizontal / horizontal)
    return cap


RK4_MAX_STEP_DRAG = 0.25  # k d of one RK4 step, at most (rk4_transition)


def rk4_transition(k: float, h: FloatArray, doublings: int = 12) -> FloatArray:
    """(M, 3, 3) maps of ``[r, v, a]`` over each piece by RK4 with ``2**doublings`` steps.

    For the linear ODE ``r' = v, v' = a - k v, a' = 0`` one RK4 step of length ``d`` is the
    matrix ``I + dA + (dA)^2/2 + (dA)^3/6 + (dA)^4/24``; squaring it ``doublings`` times is the
    same integration with ``2**doublings`` equal steps. This is the verifier's own numerical
    integration: it never calls :func:`piece_factors`.

    A piece with ``k h`` beyond :data:`RK4_MAX_STEP_DRAG` times ``2**doublings`` gets more
    doublings, so every step keeps ``k d`` at most that: RK4 is unstable from ``k d = 2.79`` on,
    and a 1000 s cruise under a 1 cm/s limit with drag 10/s overflowed to NaN at 4096 steps, so
    the verifier refused even stop-and-go.
    """
    h = np.asarray(h, dtype=float).reshape(-1)
    stiffest = k * float(np.max(h, initial=0.0))
    if stiffest > RK4_MAX_STEP_DRAG * 2.0**doublings:
        doublings = math.ceil(math.log2(stiffest / RK4_MAX_STEP_DRAG))
    generator = np.array([[0.0, 1.0, 0.0], [0.0, -k, 1.0], [0.0, 0.0, 0.0]])
    step = (h / 2.0**doublings)[:, None, None] * generator
    eye = np.broadcast_to(np.eye(3), step.shape)
    step2 = step @ step
    step3 = step2 @ step
    step4 = step3 @ step
    transition = eye + step + step2 / 2.0 + step3 / 6.0 + step4 / 24.0
    for _ in range(doublings):
        transition = transition @ transition
    result: FloatArray = transition
    return result
