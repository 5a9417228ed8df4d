"""Free-step NLP (CasADi + IPOPT/MUMPS, exact sparse Hessian), multiple shooting.

Decision variables are the piece durations ``dt_k``, thrusts ``u_k`` and the knot
velocities ``v_k``; positions are not variables because a leg's end position is a sum over
its own pieces. Piece ``k`` couples only to its neighbours, so the KKT matrix is banded and
an IPOPT iteration costs O(N). The expressions are built as whole-matrix SX operations and
everything that varies between problems of one shape (waypoints, start and end state,
limits) enters through bounds and parameters, so a compiled solver is reused for every
problem with the same number of legs and pieces. Building one costs ~1.2 s at 800
viewpoints (CasADi's symbolic Jacobian and Hessian), so the pipeline builds it in a thread
while Clarabel solves the warm start (:func:`prepare_solver`).

Measured on the 800-viewpoint survey (1 km x 1 km, K = 3, 22 369 variables): an IPOPT
iteration costs ~45 ms, almost all of it MUMPS factorising the banded KKT matrix (about two
factorisations per iteration for the inertia correction), so the time is iterations: 168 of
them before, 21 with the phase-aligned warm start, the split regulariser and the probing
barrier oracle below.

The thrust set is either the sphere ``|u| = u_max`` (the paper, Pontryagin's boundary
control) or the ball ``|u| <= u_max`` (needed where ``v_max`` binds: a cruise piece holds
``u = -g``, inside the ball).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np

from onboard.planning.dynamics import clip_thrust, piece_factors, tilt_tangent
from onboard.planning.leg_speed import knot_horizontal_bounds, knot_vertical_bounds
from onboard.planning.legs import LegLayout
from onboard.planning.problem import FloatArray, PlanningProblem

ThrustSet = Literal["sphere", "ball"]

# Bounds the NLP sees are pulled in by this much (relative) so IPOPT's tolerance and the
# re-shoot's corrections stay inside the verifier's limits.
MARGIN = 1e-7
UNBOUNDED_XY_M_S = 1.0e3  # an inner knot without a horizontal bound of its own

_CACHE_SIZE = 8
REGULARISATION = 0.0
THRUST_REGULARISATION = 0.0
# Within a leg, two pieces of equal thrust may trade duration freely: the optimum is a flat
# valley and IPOPT wandered along it for 100+ iterations on an 800-viewpoint survey (the
# objective had converged to 1e-7 by iteration 26 of 168). A penalty on the squared
# difference of neighbouring piece lengths (scaled to the mean piece) picks the even split;
# at 1e-4 it costs at most ~1e-4 of the time (measured: none, it found a better optimum) and
# took that survey from 168 to 34 iterations.
SPLIT_REGULARISATION = 1e-4
# IPOPT's barrier update: its default "quality-function" oracle costs several extra
# back-solves per iteration and, on long surveys, twice the iterations of "probing" (measured
# at 490-800 viewpoints: 21-26 iterations instead of 34-127, 0.8-1.0 s instead of 1.7-6 s).
# On a dozen legs probing wandered (the paper's grid: 102 iterations against 55), so short
# problems keep the default; both are milliseconds there.
PROBING_MIN_LEGS = 20
IPOPT_OVERRIDES: dict[str, object] = {}  # for experiments and benchmarks; empty in flight
_solvers: OrderedDict[tuple, tuple[ca.Function, _Deadline]] = OrderedDict()


@dataclass(frozen=True)
class NlpResult:
    dt: FloatArray
    thrust: FloatArray
    knot_velocities: FloatArray
    success: bool
    return_status: str
    iterations: int
    solve_time_s: float
    build_time_s: float
    duration_s: float


class _Deadline(ca.Callback):
    """IPOPT's iteration callback: stop when the caller's wall-clock deadline has passed.

    IPOPT's own ``max_wall_time`` is fixed when the solver is built; this keeps one cached
    solver per problem shape while every call gets its own time limit.
    """

    def __init__(self, nx: int, ng: int, np_: int) -> None:
        ca.Callback.__init__(self)
        self._dims = {"x": nx, "lam_x": nx, "g": ng, "lam_g": ng, "f": 1, "p": np_,
                      "lam_p": np_}
        self.at: float | None = None
        self.construct("deadline", {})

    def set(self, at: float | None) -> None:
        self.at = at

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "stop"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self._dims.get(ca.nlpsol_out(i), 0), 1)

    def eval(self, arg: list) -> list:
        return [1 if self.at is not None and time.perf_counter() > self.at else 0]


@dataclass(frozen=True)
class Features:
    """Which optional constraints a solver carries; with the shape, its cache key.

    Without drag, tilt or a horizontal norm the expressions are exactly the drag-free ones,
    so the seed paper's problem pays nothing for the airframe model.
    """

    blur: bool = False
    drag: bool = False
    tilt: bool = False
    horizontal: bool = False
    # a horizontal bound per inner knot in the parameter vector (v_max_horizontal_legs)
    horizontal_legs: bool = False


def _key(layout: LegLayout, thrust_set: ThrustSet, features: Features) -> tuple:
    # sphere and ball differ only in the thrust constraint's lower bound: one solver serves both
    return (layout.n_legs, layout.pieces_per_leg, features)


def _build(layout: LegLayout, thrust_set: ThrustSet,
           features: Features) -> tuple[ca.Function, _Deadline]:
    m = layout.n_pieces
    n_legs = layout.n_legs
    n_wp = len(layout.speed_bounded_knots) if features.blur else 0
    dt = ca.SX.sym("dt", m)
    u = ca.SX.sym("u", 3, m)
    v = ca.SX.sym("v", 3, m + 1)
    # p = [u_max, g (3), time scale, drag k, tan(tilt), v_max_horizontal, v_blur (n_wp)]
    # ... + [v_xy per inner knot (m - 1)] with horizontal_legs
    n_xy_p = m - 1 if features.horizontal_legs else 0
    p = ca.SX.sym("p", 8 + n_wp + n_xy_p)
    u_max, g, t_ref = p[0], p[1:4], p[4]
    drag, tan_tilt, v_xy, v_blur = p[5], p[6], p[7], p[8:8 + n_wp]
    h = ca.repmat(dt.T, 3, 1)
    acc = u + ca.repmat(g, 1, m)
    if features.drag:
        decay, phi1, phi2 = piece_factors(drag, dt.T, exp=ca.exp, where=ca.if_else)
        decay, phi1, phi2 = (ca.repmat(x, 3, 1) for x in (decay, phi1, phi2))
        defect = v[:, 1:] - decay * v[:, :-1] - phi1 * acc
        step = phi1 * v[:, :-1] + phi2 * acc
    else:
        defect = v[:, 1:] - v[:, :-1] - acc * h
        step = v[:, :-1] * h + 0.5 * acc * h * h
    # leg sums as one sparse matrix product: piece k belongs to leg k // pieces_per_leg
    leg_sum = ca.DM(ca.Sparsity.triplet(m, n_legs, list(range(m)),
                                        [int(x) for x in layout.leg_of_piece]), 1.0)
    displacement = ca.mtimes(step, leg_sum)
    thrust = (ca.sum1(u * u) / (u_max * u_max) - 1.0).T
    constraints = [ca.vec(defect), ca.vec(displacement), thrust]
    if features.blur:
        knots = list(layout.speed_bounded_knots)
        vw = v[:, knots]
        constraints.append(ca.sum1(vw * vw).T / (v_blur * v_blur) - 1.0)
    if features.tilt:
        # |u_xy|^2 <= tan^2 u_z^2 with u_z <= 0 (a bound): the upper nappe of PX4's tilt cone
        constraints.append(((ca.sum1(u[:2, :] * u[:2, :]) - tan_tilt**2 * u[2, :] ** 2)
                            / (u_max * u_max)).T)
    if features.horizontal or features.horizontal_legs:
        inner = v[:2, 1:m]
        limit = p[8 + n_wp:].T if features.horizontal_legs else v_xy
        constraints.append((ca.sum1(inner * inner) / (limit * limit) - 1.0).T)
    x = ca.vertcat(dt, ca.vec(u), ca.vec(v))
    g_all = ca.vertcat(*constraints)
    # A tiny penalty on uneven piece lengths removes the flat directions (two pieces with equal
    # thrust can trade time freely) that otherwise leave IPOPT wandering near the optimum.
    spread = ca.sumsqr(dt * (m / t_ref)) / m
    effort = ca.sumsqr(u / u_max) / m
    per = layout.pieces_per_leg
    within_leg = np.ones(max(m - 1, 0))
    within_leg[per - 1::per] = 0.0  # no penalty across a waypoint
    split = (ca.dot(ca.DM(within_leg), ((dt[1:] - dt[:-1]) * (m / t_ref)) ** 2) / m
             if m > 1 else ca.SX(0.0))
    f = (ca.sum1(dt) / t_ref + REGULARISATION * spread + THRUST_REGULARISATION * effort
         + SPLIT_REGULARISATION * split)
    nlp = {"x": x, "p": p, "f": f, "g": g_all}
    deadline = _Deadline(x.numel(), g_all.numel(), p.numel())
    options = {
        "print_time": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.linear_solver": "mumps",
        # 1e-6 on the scaled problem is microseconds on a survey; the re-shoot removes the
        # remaining constraint violation exactly, so a tighter tolerance only buys IPOPT's
        # slow tail in the flat directions of zero-length pieces
        "ipopt.tol": 1e-6,
        "ipopt.constr_viol_tol": 1e-6,
        "ipopt.acceptable_tol": 1e-4,
        "ipopt.acceptable_constr_viol_tol": 1e-5,
        "ipopt.acceptable_iter": 15,
        "ipopt.max_iter": 1000,
        "ipopt.mu_strategy": "adaptive",
        # keep IPOPT close to the SOCP warm start instead of pushing it to the central path:
        # measured 24-58 iterations instead of 46-168 on 200-800 viewpoint lawnmowers
        "ipopt.mu_init": 1e-4,
        "ipopt.bound_push": 1e-6,
        "ipopt.bound_frac": 1e-6,
        "ipopt.bound_relax_factor": 0.0,
        "ipopt.honor_original_bounds": "yes",
        "iteration_callback": deadline,
    }
    if layout.n_legs >= PROBING_MIN_LEGS:
        options["ipopt.mu_oracle"] = "probing"
    options.update(IPOPT_OVERRIDES)
    return ca.nlpsol("minimum_time", "ipopt", nlp, options), deadline


_cache_lock = threading.Lock()
_building: dict[tuple, threading.Event] = {}


def _solver(layout: LegLayout, thrust_set: ThrustSet,
            features: Features) -> tuple[ca.Function, _Deadline, float]:
    """The cached solver for this shape, built here or by a :func:`prepare_solver` thread.

    The build time returned includes any wait for another thread's build of the same
    shape (0.0 when the solver was ready): it is what this call cost.
    """
    key = _key(layout, thrust_set, features)
    started = time.perf_counter()
    waited = False
    while True:
        with _cache_lock:
            if key in _solvers:
                _solvers.move_to_end(key)
                return (*_solvers[key], time.perf_counter() - started if waited else 0.0)
            pending = _building.get(key)
            mine = pending is None
            if pending is None:
                pending = _building[key] = threading.Event()
        if not mine:
            pending.wait()
            waited = True
            continue
        try:
            built = _build(layout, thrust_set, features)
            with _cache_lock:
                _solvers[key] = built
                while len(_solvers) > _CACHE_SIZE:
                    _solvers.popitem(last=False)
        finally:
            with _cache_lock:
                del _building[key]
            pending.set()
        return (*built, time.perf_counter() - started)


def solver_features(problem: PlanningProblem, layout: LegLayout) -> Features:
    """The optional constraints the solver for ``problem`` carries."""
    return Features(
        blur=problem.v_blur is not None and bool(layout.speed_bounded_knots),
        drag=problem.drag_per_s > 0.0,
        tilt=problem.tilt_max_deg is not None,
        horizontal=problem.v_max_horizontal is not None and layout.n_pieces > 1,
        horizontal_legs=problem.v_max_horizontal_legs is not None and layout.n_pieces > 1,
    )


def prepare_solver(layout: LegLayout, features: Features) -> float:
    """Build (or find) the solver for this shape; returns the seconds it took.

    Building costs about 1.2 s at 800 viewpoints and needs only the shape, not the SOCP's
    answer, so :func:`onboard.planning.pipeline.plan` runs it in a thread while Clarabel
    solves the warm start (both release the GIL: measured 1.3 s for the pair instead of 1.65).
    A solver instance is not re-entrant: two threads must not solve the same shape at once.
    """
    return _solver(layout, "ball", features)[2]


def _knot_xy_param(problem: PlanningProblem, layout: LegLayout, features: Features) -> FloatArray:
    """The inner knots' horizontal bounds for the parameter vector (empty without per-leg
    bounds); a knot without one gets a bound no multicopter reaches."""
    if not features.horizontal_legs:
        return np.zeros(0)
    bounds = knot_horizontal_bounds(problem, layout)
    inner = (np.full(layout.n_pieces - 1, np.inf) if bounds is None
             else bounds[1:layout.n_pieces])
    return np.where(np.isfinite(inner), inner * (1.0 - MARGIN), UNBOUNDED_XY_M_S)


def solve_nlp(
    problem: PlanningProblem,
    layout: LegLayout,
    *,
    dt: FloatArray,
    thrust: FloatArray,
    knot_velocities: FloatArray,
    thrust_set: ThrustSet = "ball",
    time_limit_s: float | None = None,
) -> NlpResult:
    """Minimise total time from the warm start (dt, thrust, knot velocities)."""
    m = layout.n_pieces
    features = solver_features(problem, layout)
    solver, deadline, build_time = _solver(layout, thrust_set, features)
    u_max = problem.u_max * (1.0 - MARGIN)
    v_lower = problem.velocity_lower * (1.0 - MARGIN)
    v_upper = problem.velocity_upper * (1.0 - MARGIN)
    blur = problem.waypoint_v_blur
    v_blur = (blur[np.asarray(layout.speed_bounded_waypoints, dtype=np.int64)] * (1.0 - MARGIN)
              if features.blur and blur is not None else np.zeros(0))
    tan_tilt = tilt_tangent(problem)
    tilt_param = 1.0 if tan_tilt is None else tan_tilt * (1.0 - MARGIN)
    v_xy = (1.0 if problem.v_max_horizontal is None
            else problem.v_max_horizontal * (1.0 - MARGIN))
    t_ref = max(float(np.sum(dt)), 1e-3)

    inf = np.inf
    lb_dt, ub_dt = np.zeros(m), np.full(m, inf)
    lb_u = np.full((m, 3), -inf)
    ub_u = np.full((m, 3), inf)
    if problem.min_thrust_up > 0.0:
        ub_u[:, 2] = -problem.min_thrust_up * (1.0 + MARGIN)
    elif features.tilt:
        ub_u[:, 2] = 0.0  # the cone's upper nappe: thrust points up
    lb_v = np.tile(v_lower, (m + 1, 1))
    ub_v = np.tile(v_upper, (m + 1, 1))
    knot_z = knot_vertical_bounds(problem, layout)
    if knot_z is not None:  # a leg's own |v_d| bound (0: level)
        ub_v[:, 2] = np.minimum(ub_v[:, 2], knot_z * (1.0 - MARGIN))
        lb_v[:, 2] = np.maximum(lb_v[:, 2], -knot_z * (1.0 - MARGIN))
    lb_v[0] = ub_v[0] = problem.v0
    lb_v[-1] = ub_v[-1] = problem.v_end
    lbx = np.concatenate([lb_dt, lb_u.ravel(), lb_v.ravel()])
    ubx = np.concatenate([ub_dt, ub_u.ravel(), ub_v.ravel()])

    n_wp = v_blur.size
    n_tilt = m if features.tilt else 0
    n_xy = m - 1 if features.horizontal or features.horizontal_legs else 0
    disp = layout.leg_displacements.ravel()
    lower_thrust = 0.0 if thrust_set == "sphere" else -inf
    lbg = np.concatenate([np.zeros(3 * m), disp, np.full(m, lower_thrust),
                          np.full(n_wp + n_tilt + n_xy, -inf)])
    ubg = np.concatenate([np.zeros(3 * m), disp, np.zeros(m), np.zeros(n_wp + n_tilt + n_xy)])

    u0 = np.asarray(thrust, dtype=float).reshape(m, 3)
    if thrust_set == "sphere":
        norm = np.linalg.norm(u0, axis=1, keepdims=True)
        u0 = np.where(norm > 1e-9, u0 / np.maximum(norm, 1e-12) * u_max, u0)
    if features.tilt:  # start inside the cone: IPOPT's feasibility phase is slower
        u0 = clip_thrust(problem, u0)
    v_init = np.clip(np.asarray(knot_velocities, dtype=float).reshape(m + 1, 3), v_lower, v_upper)
    x0 = np.concatenate([np.asarray(dt, dtype=float), u0.ravel(), v_init.ravel()])
    x0 = np.clip(x0, lbx, ubx)
    params = np.concatenate([[u_max], problem.gravity,
                             [t_ref, problem.drag_per_s, tilt_param, v_xy], v_blur,
                             _knot_xy_param(problem, layout, features)])

    started = time.perf_counter()
    deadline.set(None if time_limit_s is None else started + time_limit_s)
    try:
        sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, p=params)
    finally:
        deadline.set(None)
    elapsed = time.perf_counter() - started
    stats = solver.stats()
    x = np.asarray(sol["x"], dtype=float).ravel()
    out_dt = np.maximum(x[:m], 0.0)
    out_u = x[m:4 * m].reshape(m, 3)
    out_v = x[4 * m:].reshape(m + 1, 3)
    status = str(stats.get("return_status", "unknown"))
    if status == "User_Requested_Stop":
        status = "Maximum_WallTime_Exceeded"
    success = status in {"Solve_Succeeded", "Solved_To_Acceptable_Level"}
    return NlpResult(dt=out_dt, thrust=out_u, knot_velocities=out_v, success=success,
                     return_status=status, iterations=int(stats.get("iter_count", 0)),
                     solve_time_s=elapsed, build_time_s=build_time,
                     duration_s=float(np.sum(out_dt)))

