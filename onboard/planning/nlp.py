"""Free-step NLP (CasADi + IPOPT/MUMPS, exact sparse Hessian), multiple shooting.

Decision variables are the piece durations ``dt_k``, thrusts ``u_k`` and the knot
velocities ``v_k``; positions are not variables because a leg's end position is a sum over
its own pieces. Piece ``k`` couples only to its neighbours, so the KKT matrix is banded and
an IPOPT iteration costs O(N). The expressions are built as whole-matrix MX operations and
everything that varies between problems of one shape (waypoints, start and end state,
limits) enters through bounds and parameters, so a compiled solver is reused for every
problem with the same number of legs and pieces. Building one cost ~1.4-1.6 s of CPU at 800
viewpoints while CasADi derived the Jacobian and Hessian of the whole graph; assembled from
one piece's derivatives (:mod:`onboard.planning.nlp_derivatives`) ~0.8 s in SX and ~0.15 s
in MX (nothing expanded per piece), and the pipeline builds it in a thread while Clarabel
solves the warm start (:func:`prepare_solver`).

Measured on the 800-viewpoint survey (1 km x 1 km, K = 3, 22 369 variables): an IPOPT
iteration costs ~45 ms, almost all of it MUMPS factorising the banded KKT matrix (about two
factorisations per iteration for the inertia correction), ~33-36 ms with one BLAS thread and
the MUMPS options below (:data:`LONG_SURVEY_MUMPS`), so the time is iterations: 168 of
them before, 21 with the phase-aligned warm start, the split regulariser and the probing
barrier oracle below.

The thrust set is either the sphere ``|u| = u_max`` (the paper, Pontryagin's boundary
control) or the ball ``|u| <= u_max`` (needed where ``v_max`` binds: a cruise piece holds
``u = -g``, inside the ball).
"""

from __future__ import annotations

import bisect
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal, TypeVar

import casadi as ca
import numpy as np

from onboard.planning.blas import single_threaded_blas
from onboard.planning.dynamics import ThrustBall, piece_factors
from onboard.planning.leg_speed import knot_horizontal_bounds, knot_vertical_bounds
from onboard.planning.legs import LegLayout
from onboard.planning.nlp_derivatives import ConstraintLayout, NlpSymbols, derivative_functions
from onboard.planning.problem import FloatArray, PlanningProblem

# Bounds the NLP sees are pulled in by this much (relative) so IPOPT's tolerance and the
# re-shoot's corrections stay inside the verifier's limits.
MARGIN = 1e-7
UNBOUNDED_XY_M_S = 1.0e3  # an inner knot without a horizontal bound of its own

_CACHE_SIZE = 8
REGULARISATION = 0.0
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
# On a long survey without a blur bound (1 km^2 at 80 m, vz 3 / 1.5) IPOPT had the time to
# 2e-6 by iteration 41 and then crept along the flat valley of the cruise legs (lateral and
# vertical motion the time does not see) for 86 more iterations at a constraint violation of
# ~1e-4, which the exact re-shoot removes anyway. From PROBING_MIN_LEGS legs on, five
# iterations in a row that change the objective by less than 1e-6 (relative) at an overall
# error below 1e-3 end the solve: 127 -> 43 iterations there for the same time (to 1e-7),
# none fewer or more on the daemon's job (46), 1 km^2 with v_blur (21) or with PX4's
# airframe (52).
LONG_SURVEY_ACCEPTABLE: dict[str, bool | int | float | str] = {
    "ipopt.acceptable_tol": 1e-3,
    "ipopt.acceptable_constr_viol_tol": 1e-3,
    "ipopt.acceptable_iter": 5,
    "ipopt.acceptable_obj_change_tol": 1e-6,
}
# The linear algebra of an iteration (measured at 800 viewpoints, same iterates to the last
# digit, CPU s of IPOPT for km2-80m / daemon-800 / km2-80m-noblur: 0.93 / 1.89 / 2.33 before,
# 0.70 / 1.45 / 1.97 with both): IPOPT's default of at least one iterative refinement step per
# KKT solve is a back-solve and a residual that the banded system does not need (IPOPT still
# refines when the residual ratio exceeds its residual_ratio_max); MUMPS's workspace of
# 1000 % over its estimate is allocated and touched on every factorisation, 20 % is enough
# (IPOPT grows it and refactorises if MUMPS ever asks for more). Only from
# LONG_SURVEY_MUMPS_MIN_LEGS legs on: a few dozen legs factorise in microseconds, and there
# these options only moved IPOPT's path (the paper's flight: its K = 7 refinement ran out of
# iterations; SIH's paper-area-50, 21 legs: 45 -> 75 iterations for the same time).
LONG_SURVEY_MUMPS_MIN_LEGS = 100
LONG_SURVEY_MUMPS: dict[str, bool | int | float | str] = {
    "ipopt.min_refinement_steps": 0,
    "ipopt.mumps_mem_percent": 20,
    # Where the Hessian is not convex on the constraints' null space (the daemon's job under
    # PX4's vertical bounds: nearly every iteration), IPOPT raises its regularisation by 8x
    # until the inertia is right; by 3x it stops at a smaller one, the step stays closer to
    # Newton's and each retry is one factorisation. Measured: daemon-800 47 -> 37
    # iterations, sih-km2-80m 52 -> 45, km2-80m 21 -> 21, km2-80m-noblur 42 -> 44, the
    # same survey times (to 1e-7).
    "ipopt.perturb_inc_fact": 3.0,
}
# What CasADi's and IPOPT's options take (CasADi's own stubs name no public alias).
IpoptValue = bool | int | float | str
IPOPT_OVERRIDES: dict[str, IpoptValue] = {}  # for experiments and benchmarks; empty in flight
# Jacobian and Hessian assembled from one piece's derivatives (:mod:`nlp_derivatives`):
# measured at 800 viewpoints 1.4 s -> ~0.3 s of solver build; False lets CasADi derive them
# from the whole graph (the reference the tests compare against).
ASSEMBLED_DERIVATIVES = True
_solvers: OrderedDict[_Key, tuple[ca.Function, _Deadline]] = OrderedDict()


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


@dataclass(frozen=True)
class Plateau:
    """When the iteration callback ends a solve that has stopped paying (:data:`PLATEAU`)."""

    min_iterations: int  # never before this iteration
    window: int  # the gain is measured against a feasible iterate at least this far back
    relative_gain: float  # ... and must be below this (relative to the objective)
    constr_viol: float  # only an iterate this feasible (max violation of g, unscaled) counts


# With the airframe model IPOPT often has the time to 1e-4 early and then creeps for hundreds
# of iterations through a degenerate region (dual infeasibility 1e2-1e4 under large
# regularisation), which its acceptable stop never sees: the overall error includes the dual
# infeasibility. The callback ends the solve at a feasible iterate that is the best feasible
# one so far and has gained less than 1e-4 (relative) over the latest feasible iterate at
# least 15 iterations back, from iteration 20 on. Feasible means IPOPT's
# acceptable_constr_viol_tol (1e-5): what its own acceptable stop hands the re-shoot. Measured
# (plan(), IPOPT iterations, survey time): PX4 SIH's paper grid 298 -> 156 (16.2660 -> 16.2688
# s), its paper flight 341 -> 197 (14.1511 -> 14.1523 s), sih-3d-20 468 -> 366 and faster
# (149.506 -> 149.431 s: the K = 7 refinement used to run out of its 300 iterations and be
# thrown away); with three random 3-D sets on SIH's airframe (tilt 35/45 deg) and the
# drag-free paper grid, flight and zigzag-150 (untouched: their iterates are infeasible until
# IPOPT converges), 2832 -> 1771 in all, where the refinement had run out up to 0.35 % faster,
# nowhere more than 0.02 % slower (five more random sets: 4181 -> 3650, one 0.03 % slower, one
# 0.05 % faster; their K = 3 solves wander infeasible). On the same nine: a window of 10 took
# 1874, a gain of 2e-4 1877, a violation of 1e-6 1824; IPOPT's own acceptable stop with
# acceptable_tol and acceptable_dual_inf_tol at 1e20 (so only the violation, complementarity
# and objective change count; 10-15 iterations in a row changing it by < 1e-5 or 1e-6)
# 2316-2483: its iterations in a row rarely stay feasible, while the callback measures the
# gain across the infeasible excursions between feasible iterates. The 800-viewpoint surveys
# are untouched (daemon-800 37, km2-80m 21, km2-80m-noblur 44, sih-km2-80m 45: no feasible
# iterate before IPOPT's own stop). "Only the best feasible" keeps a refinement from stopping
# uphill of its warm start, where IPOPT climbs before it descends.
PLATEAU = Plateau(min_iterations=20, window=15, relative_gain=1e-4, constr_viol=1e-5)
PLATEAU_STATUS = "Stopped_On_Plateau"
_Stop = Literal["deadline", "iterations", "plateau"]


class _Deadline(ca.Callback):
    """IPOPT's iteration callback: stop when the caller's wall-clock deadline has passed, the
    caller's iteration limit is spent, or the objective has reached its plateau (:data:`PLATEAU`).

    IPOPT's own ``max_wall_time`` is fixed when the solver is built; this keeps one cached
    solver per problem shape while every call gets its own time limit.
    """

    def __init__(self, nx: int, ng: int, np_: int) -> None:
        ca.Callback.__init__(self)
        self._dims = {"x": nx, "lam_x": nx, "g": ng, "lam_g": ng, "f": 1, "p": np_, "lam_p": np_}
        self.at: float | None = None
        self.max_iterations: int | None = None
        self.iterations = 0
        self.stopped: _Stop | None = None
        self._g_bounds: tuple[FloatArray, FloatArray] | None = None
        self._feasible_iterations: list[int] = []
        self._feasible_objectives: list[float] = []
        self._best_feasible = math.inf
        self.trace: list[tuple[int, float, float]] | None = None  # for experiments
        self.construct("deadline", {})

    def set(
        self,
        at: float | None,
        max_iterations: int | None = None,
        g_bounds: tuple[FloatArray, FloatArray] | None = None,
    ) -> None:
        """Arm the callback for one solve; ``g_bounds`` (lbg, ubg) arms the plateau rule."""
        self.at = at
        self.max_iterations = max_iterations
        self.iterations = 0
        self.stopped = None
        self._g_bounds = g_bounds
        self._feasible_iterations = []
        self._feasible_objectives = []
        self._best_feasible = math.inf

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

    def has_eval_buffer(self) -> bool:
        # the raw buffers, not DMs: copying g into numpy through DM cost ~1-2 ms an
        # iteration at 800 viewpoints, the buffers nothing
        return True

    def eval_buffer(self, arg: Sequence[memoryview], res: Sequence[memoryview]) -> int:
        iteration = self.iterations
        self.iterations += 1
        if self.at is not None and time.perf_counter() > self.at:
            self.stopped = "deadline"
        elif self.max_iterations is not None and self.iterations > self.max_iterations:
            self.stopped = "iterations"
        elif self._on_plateau(iteration, arg):
            self.stopped = "plateau"
        np.frombuffer(res[0], dtype=np.float64)[:] = 0.0 if self.stopped is None else 1.0
        return 0

    def _on_plateau(self, iteration: int, arg: Sequence[memoryview]) -> bool:
        """The plateau rule at this iterate (IPOPT's ``x, f, g`` buffers in ``arg``)."""
        if self._g_bounds is None:
            return False
        f = float(np.frombuffer(arg[1], dtype=np.float64)[0])
        g = np.frombuffer(arg[2], dtype=np.float64)
        lbg, ubg = self._g_bounds
        violation = float(np.max(np.maximum(lbg - g, g - ubg), initial=0.0))
        if self.trace is not None:
            self.trace.append((iteration, f, violation))
        if violation > PLATEAU.constr_viol:
            return False
        # only the best feasible iterate so far ends the solve, judged by its gain over the
        # latest feasible iterate at least a window back (iterations arrive in order)
        best = self._best_feasible
        back = bisect.bisect_right(self._feasible_iterations, iteration - PLATEAU.window) - 1
        earlier = self._feasible_objectives[back] if back >= 0 else None
        self._feasible_iterations.append(iteration)
        self._feasible_objectives.append(f)
        self._best_feasible = min(best, f)
        if iteration < PLATEAU.min_iterations or earlier is None or f > best:
            return False
        return earlier - f <= PLATEAU.relative_gain * abs(f)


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


# CasADi's two symbol types: the solver's graph is MX, the reference's and the limit solver's SX
S = TypeVar("S", ca.SX, ca.MX)


def piece_motion(
    k: float | S, dt: S, v_start: S | ca.DM, acc: S, *, drag: bool
) -> tuple[tuple[S, S], tuple[S | ca.DM, S]]:
    """The knot update of constant-thrust pieces (one per column) as CasADi expressions: the
    one place both shooting NLPs (this planner's and the limit solver's,
    :mod:`onboard.planning.reference`) write it.

    Returns the two terms of each piece's displacement and of its end velocity,
    ``r+ - r = p1 + p2`` and ``v+ = w1 + w2``; callers subtract them one by one, so the
    expressions (and IPOPT's iterates, to the last bit) are those each solver was measured
    with. ``dt`` is a row of piece lengths, ``acc = u + g``; ``drag`` False gives the
    drag-free terms exactly, so the seed paper's problem pays nothing for the airframe model.
    """
    h = ca.repmat(dt, 3, 1)
    if drag:
        decay, phi1, phi2 = (
            ca.repmat(f, 3, 1) for f in piece_factors(k, dt, exp=ca.exp, where=ca.if_else)
        )
        return (phi1 * v_start, phi2 * acc), (decay * v_start, phi1 * acc)
    return (v_start * h, 0.5 * acc * h * h), (v_start, acc * h)


_Key = tuple[int, int, Features]


def _key(layout: LegLayout, features: Features) -> _Key:
    # sphere and ball differ only in the thrust constraint's lower bound: one solver serves both
    return (layout.n_legs, layout.pieces_per_leg, features)


def _build(layout: LegLayout, features: Features) -> tuple[ca.Function, _Deadline]:
    # MX with the assembled derivatives: every family of rows is one vectorised node and each
    # derivative one mapped call of a piece's function, so nothing is expanded per piece
    # (measured at 800 viewpoints: 0.75 s of build in SX, 0.15 s in MX, the same iterates).
    # CasADi's own derivatives (the tests' reference) need the SX graph.
    n_x, n_p = 7 * layout.n_pieces + 3, _n_parameters(layout, features)
    derivatives: dict[str, ca.Function] = {}
    if ASSEMBLED_DERIVATIVES:
        x, p = ca.MX.sym("x", n_x), ca.MX.sym("p", n_p)
        f, f_grad, f_hess, g_all, dt, u, v = _graph(x, p, layout, features)
        symbols = NlpSymbols(
            x=x,
            p=p,
            f=f,
            g=g_all,
            dt=dt,
            u=u,
            v=v,
            u_max=p[0],
            gravity=p[1:4],
            drag=p[5],
            tan_tilt=p[6],
            objective_gradient=f_grad,
            objective_hessian=f_hess,
        )
        derivatives = _assembled_derivatives(layout, features, symbols)
        nlp: dict[str, ca.MX] | dict[str, ca.SX] = {"x": x, "p": p, "f": f, "g": g_all}
        n_g = g_all.numel()
    else:
        x_sx, p_sx = ca.SX.sym("x", n_x), ca.SX.sym("p", n_p)
        f_sx, _, _, g_sx, *_ = _graph(x_sx, p_sx, layout, features)
        nlp = {"x": x_sx, "p": p_sx, "f": f_sx, "g": g_sx}
        n_g = g_sx.numel()
    deadline = _Deadline(n_x, n_g, n_p)
    options = _options(layout, deadline)
    options.update(derivatives)
    options.update(IPOPT_OVERRIDES)
    solver = ca.nlpsol("minimum_time", "ipopt", nlp, options)
    single_threaded_blas()  # after nlpsol: the IPOPT plugin has loaded CasADi's OpenBLAS
    return solver, deadline


def _options(layout: LegLayout, deadline: _Deadline) -> dict[str, IpoptValue | ca.Function]:
    """IPOPT's options for a solver of this shape (derivatives and overrides come on top)."""
    options: dict[str, IpoptValue | ca.Function] = {
        "print_time": False,
        # nothing reads the parameters' multipliers; their gradient costs ~0.15 s to build
        "calc_lam_p": False,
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
        options.update(LONG_SURVEY_ACCEPTABLE)
    if layout.n_legs >= LONG_SURVEY_MUMPS_MIN_LEGS:
        options.update(LONG_SURVEY_MUMPS)
    return options


def _n_blur_knots(layout: LegLayout, features: Features) -> int:
    """How many knots carry a ``v_blur`` bound: parameters and constraint rows alike."""
    return len(layout.speed_bounded_knots) if features.blur else 0


def _n_parameters(layout: LegLayout, features: Features) -> int:
    """``p = [u_max, g (3), time scale, drag k, tan(tilt), v_max_horizontal, v_blur (n_wp)]``
    and with ``horizontal_legs`` a horizontal bound per inner knot (m - 1)."""
    n_wp = _n_blur_knots(layout, features)
    return 8 + n_wp + (layout.n_pieces - 1 if features.horizontal_legs else 0)


def _graph(x: S, p: S, layout: LegLayout, features: Features) -> tuple[S, S, S, S, S, S, S]:
    """The NLP's objective and constraint rows in ``x = [dt, vec(u), vec(v)]`` and ``p``:
    ``[f, objective gradient, objective Hessian, *constraint families, dt, u, v]``."""
    m = layout.n_pieces
    n_wp = _n_blur_knots(layout, features)
    dt = x[:m]
    u = ca.reshape(x[m : 4 * m], 3, m)
    v = ca.reshape(x[4 * m :], 3, m + 1)
    u_max, g, t_ref = p[0], p[1:4], p[4]
    drag, tan_tilt, v_xy, v_blur = p[5], p[6], p[7], p[8 : 8 + n_wp]
    acc = u + ca.repmat(g, 1, m)
    (p1, p2), (w1, w2) = piece_motion(drag, dt.T, v[:, :-1], acc, drag=features.drag)
    defect = v[:, 1:] - w1 - w2
    step = p1 + p2
    # leg sums as one sparse matrix product: piece k belongs to leg k // pieces_per_leg
    leg_of_piece = [int(leg) for leg in layout.leg_of_piece]
    leg_sum = ca.DM(ca.Sparsity.triplet(m, layout.n_legs, list(range(m)), leg_of_piece), 1.0)
    displacement = ca.mtimes(step, leg_sum)
    thrust = (ca.sum1(u * u) / (u_max * u_max) - 1.0).T
    constraints = [ca.vec(defect), ca.vec(displacement), thrust]
    if features.blur:
        vw = v[:, list(layout.speed_bounded_knots)]
        constraints.append(ca.sum1(vw * vw).T / (v_blur * v_blur) - 1.0)
    if features.tilt:
        # |u_xy|^2 <= tan^2 u_z^2 with u_z <= 0 (a bound): the upper nappe of PX4's tilt cone
        constraints.append(
            ((ca.sum1(u[:2, :] * u[:2, :]) - tan_tilt**2 * u[2, :] ** 2) / (u_max * u_max)).T
        )
    if features.horizontal or features.horizontal_legs:
        inner = v[:2, 1:m]
        limit = p[8 + n_wp :].T if features.horizontal_legs else v_xy
        constraints.append((ca.sum1(inner * inner) / (limit * limit) - 1.0).T)
    f, f_grad, f_hess = _objective(layout)(dt, t_ref)
    return f, f_grad, f_hess, ca.vertcat(*constraints), dt, u, v


def _objective(layout: LegLayout) -> ca.Function:
    """``(dt, time scale) -> (f, its gradient, the upper triangle of its Hessian)`` in SX.

    The objective depends on the piece lengths only, so its derivatives come from this small
    graph, not from the whole NLP's.
    """
    m = layout.n_pieces
    dt = ca.SX.sym("dt", m)
    t_ref = ca.SX.sym("t_ref")
    # A tiny penalty on uneven piece lengths removes the flat directions (two pieces with equal
    # thrust can trade time freely) that otherwise leave IPOPT wandering near the optimum.
    spread = ca.sumsqr(dt * (m / t_ref)) / m
    per = layout.pieces_per_leg
    within_leg = np.ones(max(m - 1, 0))
    within_leg[per - 1 :: per] = 0.0  # no penalty across a waypoint
    split = (
        ca.dot(ca.DM(within_leg), ((dt[1:] - dt[:-1]) * (m / t_ref)) ** 2) / m
        if m > 1
        else ca.SX(0.0)
    )
    f = ca.sum1(dt) / t_ref + REGULARISATION * spread + SPLIT_REGULARISATION * split
    hessian, gradient = ca.hessian(f, dt)
    return ca.Function("objective", [dt, t_ref], [f, gradient, ca.triu(hessian)])


def _assembled_derivatives(
    layout: LegLayout, features: Features, symbols: NlpSymbols
) -> dict[str, ca.Function]:
    """:func:`nlp_derivatives.derivative_functions` for :func:`_build`'s parameter layout."""
    m, p = layout.n_pieces, symbols.p
    n_wp = _n_blur_knots(layout, features)
    xy_bound = p[8 + n_wp :] if features.horizontal_legs else p[7] if features.horizontal else None
    constraints = ConstraintLayout(
        n_pieces=m,
        n_legs=layout.n_legs,
        leg_of_piece=layout.leg_of_piece,
        blur_knots=np.asarray(layout.speed_bounded_knots if features.blur else (), dtype=np.int64),
        blur_bound=p[8 : 8 + n_wp] if features.blur else None,
        tilt=features.tilt,
        xy_bound=xy_bound if m > 1 else None,
    )
    return derivative_functions(symbols, constraints, _piece_rows(features))


def _piece_rows(features: Features) -> Callable[..., list[ca.SX]]:
    """One piece's rows of :func:`_build`'s constraints (defect, step, thrust, tilt) in its
    own variables: what :mod:`nlp_derivatives` differentiates."""

    def rows(dt: ca.SX, u: ca.SX, v_a: ca.SX, v_b: ca.SX, u_max: ca.SX, q: ca.SX) -> list[ca.SX]:
        g, drag, tan_tilt = q[0:3], q[3], q[4]
        (p1, p2), (w1, w2) = piece_motion(drag, dt, v_a, u + g, drag=features.drag)
        out = [v_b - w1 - w2, p1 + p2, ca.sumsqr(u) / (u_max * u_max) - 1.0]
        if features.tilt:
            out.append((ca.sumsqr(u[:2]) - tan_tilt**2 * u[2] ** 2) / (u_max * u_max))
        return out

    return rows


_cache_lock = threading.Lock()
_building: dict[_Key, threading.Event] = {}


def _solver(layout: LegLayout, features: Features) -> tuple[ca.Function, _Deadline, float]:
    """The cached solver for this shape, built here or by a :func:`prepare_solver` thread.

    The build time returned includes any wait for another thread's build of the same
    shape (0.0 when the solver was ready): it is what this call cost.
    """
    key = _key(layout, features)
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
            built = _build(layout, features)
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

    Building costs about 0.15 s of CPU at 800 viewpoints and needs only the shape, not the SOCP's
    answer, so :func:`onboard.planning.pipeline.plan` runs it in a thread while Clarabel
    solves the warm start (both release the GIL: measured 1.3 s for the pair instead of 1.65).
    A solver instance is not re-entrant: two threads must not solve the same shape at once.
    """
    return _solver(layout, features)[2]


@dataclass(frozen=True)
class _Bounds:
    lbx: FloatArray
    ubx: FloatArray
    lbg: FloatArray
    ubg: FloatArray


def _bounds(
    problem: PlanningProblem,
    layout: LegLayout,
    thrust_set: ThrustBall,
    features: Features,
) -> _Bounds:
    """Variable bounds ``[dt, u, v]`` and constraint bounds in :func:`_build`'s order."""
    m = layout.n_pieces
    n_blur = _n_blur_knots(layout, features)
    inf = np.inf
    lb_u = np.full((m, 3), -inf)
    ub_u = np.full((m, 3), inf)
    if thrust_set.min_thrust_up > 0.0:
        ub_u[:, 2] = -thrust_set.min_thrust_up * (1.0 + MARGIN)
    elif features.tilt:
        ub_u[:, 2] = 0.0  # the cone's upper nappe: thrust points up
    lb_v = np.tile(problem.velocity_lower * (1.0 - MARGIN), (m + 1, 1))
    ub_v = np.tile(problem.velocity_upper * (1.0 - MARGIN), (m + 1, 1))
    knot_z = knot_vertical_bounds(problem, layout)
    if knot_z is not None:  # a leg's own |v_d| bound (0: level)
        ub_v[:, 2] = np.minimum(ub_v[:, 2], knot_z * (1.0 - MARGIN))
        lb_v[:, 2] = np.maximum(lb_v[:, 2], -knot_z * (1.0 - MARGIN))
    lb_v[0] = ub_v[0] = problem.v0
    lb_v[-1] = ub_v[-1] = problem.v_end
    n_tilt = m if features.tilt else 0
    n_xy = m - 1 if features.horizontal or features.horizontal_legs else 0
    disp = layout.leg_displacements.ravel()
    lower_thrust = 0.0 if thrust_set.sphere else -inf
    return _Bounds(
        lbx=np.concatenate([np.zeros(m), lb_u.ravel(), lb_v.ravel()]),
        ubx=np.concatenate([np.full(m, inf), ub_u.ravel(), ub_v.ravel()]),
        lbg=np.concatenate(
            [np.zeros(3 * m), disp, np.full(m, lower_thrust), np.full(n_blur + n_tilt + n_xy, -inf)]
        ),
        ubg=np.concatenate([np.zeros(3 * m), disp, np.zeros(m), np.zeros(n_blur + n_tilt + n_xy)]),
    )


def _parameters(
    problem: PlanningProblem,
    layout: LegLayout,
    thrust_set: ThrustBall,
    features: Features,
    t_ref: float,
) -> FloatArray:
    """``p`` of :func:`_build`: the limits in force, pulled in by :data:`MARGIN`."""
    blur = problem.waypoint_v_blur
    v_blur = (
        blur[np.asarray(layout.speed_bounded_waypoints, dtype=np.int64)] * (1.0 - MARGIN)
        if features.blur and blur is not None
        else np.zeros(0)
    )
    tan_tilt = thrust_set.tan_tilt
    tilt_param = 1.0 if tan_tilt is None else tan_tilt * (1.0 - MARGIN)
    v_xy = 1.0 if problem.v_max_horizontal is None else problem.v_max_horizontal * (1.0 - MARGIN)
    return np.concatenate(
        [
            [thrust_set.u_max * (1.0 - MARGIN)],
            problem.gravity,
            [t_ref, problem.drag_per_s, tilt_param, v_xy],
            v_blur,
            _knot_xy_param(problem, layout, features),
        ]
    )


def _knot_xy_param(problem: PlanningProblem, layout: LegLayout, features: Features) -> FloatArray:
    """The inner knots' horizontal bounds for the parameter vector (empty without per-leg
    bounds); a knot without one gets a bound no multicopter reaches."""
    if not features.horizontal_legs:
        return np.zeros(0)
    bounds = knot_horizontal_bounds(problem, layout)
    inner = np.full(layout.n_pieces - 1, np.inf) if bounds is None else bounds[1 : layout.n_pieces]
    return np.where(np.isfinite(inner), inner * (1.0 - MARGIN), UNBOUNDED_XY_M_S)


@dataclass(frozen=True)
class WarmStart:
    """Where IPOPT starts: piece lengths (m,), thrusts (m, 3) and knot velocities (m + 1, 3)
    of the same layout (the SOCP's, or a finer split of a solution)."""

    dt: FloatArray
    thrust: FloatArray
    knot_velocities: FloatArray


def solve_nlp(
    problem: PlanningProblem,
    layout: LegLayout,
    warm: WarmStart,
    *,
    thrust_set: ThrustBall | None = None,
    time_limit_s: float | None = None,
    max_iterations: int | None = None,
) -> NlpResult:
    """Minimise total time from the warm start.

    ``thrust_set`` defaults to the problem's ball (:meth:`ThrustBall.of`); with ``sphere``
    the thrust is held on ``|u| = u_max``. ``max_iterations`` stops IPOPT earlier than its
    cached solver's own limit (status ``Maximum_Iterations_Exceeded``). A solve that has
    reached its plateau (:data:`PLATEAU`) ends on a feasible iterate with status
    :data:`PLATEAU_STATUS`, a success like IPOPT's ``Solved_To_Acceptable_Level``.
    """
    m = layout.n_pieces
    thrust_set = ThrustBall.of(problem) if thrust_set is None else thrust_set
    features = solver_features(problem, layout)
    solver, deadline, build_time = _solver(layout, features)
    params = _parameters(problem, layout, thrust_set, features, max(float(np.sum(warm.dt)), 1e-3))
    bounds = _bounds(problem, layout, thrust_set, features)
    x0 = _initial_point(
        problem,
        layout,
        thrust_set,
        features,
        float(params[0]),
        bounds,
        warm,
    )
    started = time.perf_counter()
    deadline.set(
        None if time_limit_s is None else started + time_limit_s,
        max_iterations,
        (bounds.lbg, bounds.ubg),
    )
    try:
        sol = solver(
            x0=x0, lbx=bounds.lbx, ubx=bounds.ubx, lbg=bounds.lbg, ubg=bounds.ubg, p=params
        )
        stopped = deadline.stopped
    finally:
        deadline.set(None)
    elapsed = time.perf_counter() - started
    return _result(
        m,
        np.asarray(sol["x"], dtype=float).ravel(),
        solver.stats(),
        stopped,
        (elapsed, build_time),
    )


def _initial_point(
    problem: PlanningProblem,
    layout: LegLayout,
    thrust_set: ThrustBall,
    features: Features,
    u_max: float,
    bounds: _Bounds,
    warm: WarmStart,
) -> FloatArray:
    """IPOPT's ``x0`` from the warm start ``(dt, thrust, knot velocities)``: thrusts on the
    sphere when it is the set, inside the tilt cone, everything within the bounds."""
    m = layout.n_pieces
    dt, thrust, knot_velocities = warm.dt, warm.thrust, warm.knot_velocities
    u0 = np.asarray(thrust, dtype=float).reshape(m, 3)
    if thrust_set.sphere:
        norm = np.linalg.norm(u0, axis=1, keepdims=True)
        u0 = np.where(norm > 1e-9, u0 / np.maximum(norm, 1e-12) * u_max, u0)
    if features.tilt:  # start inside the cone: IPOPT's feasibility phase is slower
        u0 = thrust_set.clip(u0, problem.gravity)
    v_init = np.clip(
        np.asarray(knot_velocities, dtype=float).reshape(m + 1, 3),
        problem.velocity_lower * (1.0 - MARGIN),
        problem.velocity_upper * (1.0 - MARGIN),
    )
    x0 = np.concatenate([np.asarray(dt, dtype=float), u0.ravel(), v_init.ravel()])
    clipped: FloatArray = np.clip(x0, bounds.lbx, bounds.ubx)
    return clipped


_STOP_STATUS: dict[_Stop | None, str] = {
    "deadline": "Maximum_WallTime_Exceeded",
    "iterations": "Maximum_Iterations_Exceeded",
    "plateau": PLATEAU_STATUS,
}


def _result(
    m: int,
    x: FloatArray,
    stats: dict[str, object],
    stopped: _Stop | None,
    times_s: tuple[float, float],
) -> NlpResult:
    """IPOPT's answer as an :class:`NlpResult`; a stop by the iteration callback is named
    after its cause (``stopped``); ``times_s`` is (solve, build)."""
    out_dt = np.maximum(x[:m], 0.0)
    status = str(stats.get("return_status", "unknown"))
    if status == "User_Requested_Stop":
        status = _STOP_STATUS.get(stopped, "Maximum_WallTime_Exceeded")
    iterations = stats.get("iter_count", 0)
    return NlpResult(
        dt=out_dt,
        thrust=x[m : 4 * m].reshape(m, 3),
        knot_velocities=x[4 * m :].reshape(m + 1, 3),
        success=status in {"Solve_Succeeded", "Solved_To_Acceptable_Level", PLATEAU_STATUS},
        return_status=status,
        iterations=int(iterations) if isinstance(iterations, (int, float)) else 0,
        solve_time_s=times_s[0],
        build_time_s=times_s[1],
        duration_s=float(np.sum(out_dt)),
    )
