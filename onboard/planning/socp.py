"""Fixed-step convex warm start (Clarabel, direct sparse API).

Each leg ``l`` gets pieces of equal length ``s * tau_l`` where ``tau_l`` is the leg's time
estimate over its piece count and ``s`` one global time scale. In the time-scaled variables
``v' = s v`` and ``a' = s^2 (u + g)`` the knot dynamics are linear, and with ``lambda = s^2``
and ``sigma <= sqrt(lambda)``

    ||a' - lambda g|| <= lambda u_max           (thrust cone, exact)
    v_lower sigma <= v' <= v_upper sigma (per axis),  ||v'_wp|| <= sigma v_blur
    sigma^2 <= lambda                            (one rotated cone)

are all convex, so the smallest feasible ``s`` comes out of ONE SOCP (minimise lambda)
instead of a bisection of 15-25 solves. Decoding with ``s = sqrt(lambda)`` gives a
trajectory that satisfies every bound exactly. Only a non-zero start or end velocity
(``v'_0 = s v_0`` is not convex in lambda) needs the classic bisection on ``s``, done with
the same matrices and ``lambda, sigma`` fixed.

Position knots are not variables: a leg's end position is a linear sum over its pieces, so
the problem keeps one state (v') per knot and stays banded.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import clarabel
import numpy as np
import scipy.sparse as sp

from onboard.planning.dynamics import piece_factors, tilt_tangent
from onboard.planning.leg_speed import knot_horizontal_bounds, knot_vertical_bounds
from onboard.planning.legs import LegLayout, make_layout, piece_time_estimates
from onboard.planning.problem import FloatArray, PlanningProblem

_SOLVED = {"Solved", "AlmostSolved"}
# With drag, the final fixed-scale solve sits this far (relative) above the extrapolated
# fixed point of the scaled solves, and grows by it when that is still infeasible.
DRAG_FIXED_POINT_RTOL = 5e-4
# Clarabel's iterative refinement of its KKT solves costs ~40 % of a long survey's solve
# (800 viewpoints: 0.78 -> 0.45 s) for the same objective to 1e-8 and the same IPOPT
# iterations after it (46/47, 21/21, 43/42 on the bench's 800-viewpoint cases). On short
# paths IPOPT feels the last digits of its warm start (without: the paper's flight 86 -> 122
# iterations, the 170 deg zigzag 0.34 % slower) and the solve is milliseconds, so only
# programs of this many variables (~400 pieces) and more go without.
REFINEMENT_MAX_VARS = 2400
_INFEASIBLE = {
    "PrimalInfeasible",
    "AlmostPrimalInfeasible",
    "DualInfeasible",
    "AlmostDualInfeasible",
}


class SocpFailed(RuntimeError):
    """No feasible fixed-step solution was found (or the time limit ran out)."""


@dataclass(frozen=True)
class SocpResult:
    """The decoded warm start: piece durations, thrusts and knot velocities."""

    layout: LegLayout
    dt: FloatArray  # (M,)
    thrust: FloatArray  # (M, 3), without gravity
    knot_velocities: FloatArray  # (M + 1, 3)
    scale: float  # s: piece length = s * tau
    solves: int
    mode: str  # "scaled" (one solve) or "bisection"
    solve_time_s: float


class _Builder:
    """Sparse rows of ``A x + s = b`` grouped by cone, in the order Clarabel receives them."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []
        self.b: list[np.ndarray] = []
        self.n_rows = 0

    def add(
        self, rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, b: np.ndarray, n_new: int
    ) -> None:
        """Add ``n_new`` rows of the slack expression ``s = b + G x`` (so ``A = -G``).

        ``rows`` are local (0..n_new-1) and ``vals`` the entries of ``G``; an equality
        ``G x = rhs`` is therefore added with ``b = -rhs``.
        """
        self.rows.append(np.asarray(rows, dtype=np.int64) + self.n_rows)
        self.cols.append(np.asarray(cols, dtype=np.int64))
        self.vals.append(-np.asarray(vals, dtype=float))
        self.b.append(np.broadcast_to(np.asarray(b, dtype=float), (n_new,)).copy())
        self.n_rows += n_new

    def matrix(self, n_cols: int) -> tuple[sp.csc_matrix, np.ndarray]:
        a = sp.csc_matrix(
            (np.concatenate(self.vals), (np.concatenate(self.rows), np.concatenate(self.cols))),
            shape=(self.n_rows, n_cols),
        )
        return a, np.concatenate(self.b)


@dataclass(frozen=True)
class _Program:
    p: sp.csc_matrix
    q: np.ndarray
    a: sp.csc_matrix
    b: np.ndarray
    cones: list[object]
    n_vars: int


def _drag_terms(
    problem: PlanningProblem, tau: np.ndarray, scale: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(e, phi1 / dt, phi2 / dt^2)`` of each piece at ``dt = scale tau``: the coefficients
    that keep the time-scaled knot equations linear (``(1, 1, 1/2)`` without drag)."""
    m = tau.shape[0]
    if problem.drag_per_s == 0.0:
        return np.ones(m), np.ones(m), np.full(m, 0.5)
    dt = scale * tau
    decay, phi1, phi2 = piece_factors(problem.drag_per_s, dt)
    safe = np.where(dt > 0.0, dt, 1.0)
    return (
        decay,
        np.where(dt > 0.0, phi1 / safe, 1.0),
        np.where(dt > 0.0, phi2 / (safe * safe), 0.5),
    )


def _build(
    problem: PlanningProblem,
    layout: LegLayout,
    tau: np.ndarray,
    fixed_scale: float | None,
    drag_scale: float = 1.0,
) -> _Program:
    """The SOCP; with drag its knot coefficients are those of pieces ``drag_scale * tau``
    (exact when the solved scale equals it, see :func:`solve_socp`)."""
    m = layout.n_pieces
    n_knots = m + 1
    lam, sig = 0, 1
    v0_col = 2
    a0_col = 2 + 3 * n_knots
    n_vars = a0_col + 3 * m
    k = np.arange(m)
    axes = np.arange(3)
    vcol = v0_col + 3 * np.arange(n_knots)[:, None] + axes  # (n_knots, 3)
    acol = a0_col + 3 * k[:, None] + axes  # (m, 3)
    g = problem.gravity
    cones: list[object] = []

    decay, p1, p2 = _drag_terms(problem, tau, drag_scale if fixed_scale is None else fixed_scale)
    zero = _Builder()
    # velocity dynamics: v'_{k+1} - e_k v'_k - p1_k tau_k a'_k = 0
    rows = np.arange(3 * m).reshape(m, 3)
    zero.add(
        np.concatenate([rows.ravel()] * 3),
        np.concatenate([vcol[1:].ravel(), vcol[:-1].ravel(), acol.ravel()]),
        np.concatenate([np.ones(3 * m), -np.repeat(decay, 3), -np.repeat(p1 * tau, 3)]),
        np.zeros(3 * m),
        3 * m,
    )
    # leg displacement: sum_k p1_k tau_k v'_k + p2_k tau_k^2 a'_k = w_{l+1} - w_l
    leg = layout.leg_of_piece
    rows = 3 * leg[:, None] + axes  # (m, 3)
    zero.add(
        np.concatenate([rows.ravel(), rows.ravel()]),
        np.concatenate([vcol[:-1].ravel(), acol.ravel()]),
        np.concatenate([np.repeat(p1 * tau, 3), np.repeat(p2 * tau * tau, 3)]),
        -layout.leg_displacements.ravel(),
        3 * layout.n_legs,
    )
    # start and end velocity: v'_0 = s v0, v'_M = s v_end
    s_fix = 0.0 if fixed_scale is None else fixed_scale
    zero.add(
        np.arange(6),
        np.concatenate([vcol[0], vcol[-1]]),
        np.ones(6),
        -s_fix * np.concatenate([problem.v0, problem.v_end]),
        6,
    )
    if fixed_scale is not None:
        zero.add(
            np.arange(2),
            np.array([lam, sig]),
            np.ones(2),
            -np.array([fixed_scale**2, fixed_scale]),
            2,
        )
    cones.append(clarabel.ZeroConeT(zero.n_rows))

    nonneg = _Builder()
    inner = vcol[1:-1].ravel()
    n_in = inner.size
    if n_in:
        # sigma v_upper - v' >= 0 and sigma (-v_lower) + v' >= 0, per axis: the vertical box
        # is asymmetric (v_max_up climbing, v_max_down descending)
        r = np.arange(n_in)
        upper = np.tile(problem.velocity_upper, n_in // 3)
        lower = np.tile(-problem.velocity_lower, n_in // 3)
        knot_z = knot_vertical_bounds(problem, layout)
        if knot_z is not None:  # a leg's own |v_d| bound (0: level) at its inner knots
            upper[2::3] = np.minimum(upper[2::3], knot_z[1:-1])
            lower[2::3] = np.minimum(lower[2::3], knot_z[1:-1])
        nonneg.add(
            np.concatenate([r, r, r + n_in, r + n_in]),
            np.concatenate([np.full(n_in, sig), inner, np.full(n_in, sig), inner]),
            np.concatenate([upper, -np.ones(n_in), lower, np.ones(n_in)]),
            np.zeros(2 * n_in),
            2 * n_in,
        )
    if problem.min_thrust_up > 0.0:
        # a'_z <= lambda (g_z - m):  lambda (g_z - m) - a'_z >= 0
        nonneg.add(
            np.concatenate([k, k]),
            np.concatenate([np.full(m, lam), acol[:, 2]]),
            np.concatenate([np.full(m, g[2] - problem.min_thrust_up), -np.ones(m)]),
            np.zeros(m),
            m,
        )
    if nonneg.n_rows:
        cones.append(clarabel.NonnegativeConeT(nonneg.n_rows))

    soc = _Builder()
    # thrust: (lambda u_max, a' - lambda g) in SOC(4), one per piece
    base = 4 * k
    soc.add(
        np.concatenate([base, base + 1, base + 2, base + 3, base + 1, base + 2, base + 3]),
        np.concatenate(
            [
                np.full(m, lam),
                acol[:, 0],
                acol[:, 1],
                acol[:, 2],
                np.full(m, lam),
                np.full(m, lam),
                np.full(m, lam),
            ]
        ),
        np.concatenate(
            [
                np.full(m, problem.u_max),
                np.ones(3 * m),
                np.full(m, -g[0]),
                np.full(m, -g[1]),
                np.full(m, -g[2]),
            ]
        ),
        np.zeros(4 * m),
        4 * m,
    )
    cones.extend(clarabel.SecondOrderConeT(4) for _ in range(m))
    tan_tilt = tilt_tangent(problem)
    if tan_tilt is not None:
        # tilt: (tan (lambda g_z - a'_z), a'_x - lambda g_x, a'_y - lambda g_y) in SOC(3)
        base = 3 * k
        soc.add(
            np.concatenate([base, base, base + 1, base + 1, base + 2, base + 2]),
            np.concatenate(
                [
                    np.full(m, lam),
                    acol[:, 2],
                    acol[:, 0],
                    np.full(m, lam),
                    acol[:, 1],
                    np.full(m, lam),
                ]
            ),
            np.concatenate(
                [
                    np.full(m, tan_tilt * g[2]),
                    np.full(m, -tan_tilt),
                    np.ones(m),
                    np.full(m, -g[0]),
                    np.ones(m),
                    np.full(m, -g[1]),
                ]
            ),
            np.zeros(3 * m),
            3 * m,
        )
        cones.extend(clarabel.SecondOrderConeT(3) for _ in range(m))
    knot_xy = knot_horizontal_bounds(problem, layout)
    if knot_xy is not None and n_knots > 2:
        # horizontal speed norm at the inner knots with a bound (the leg's, or the whole
        # flight's): (sigma v_xy, v'_n, v'_e) in SOC(3)
        inner_knots = np.arange(1, n_knots - 1)
        inner_knots = inner_knots[np.isfinite(knot_xy[inner_knots])]
        n_k = inner_knots.size
        base = 3 * np.arange(n_k)
        soc.add(
            np.concatenate([base, base + 1, base + 2]),
            np.concatenate([np.full(n_k, sig), vcol[inner_knots, 0], vcol[inner_knots, 1]]),
            np.concatenate([knot_xy[inner_knots], np.ones(2 * n_k)]),
            np.zeros(3 * n_k),
            3 * n_k,
        )
        cones.extend(clarabel.SecondOrderConeT(3) for _ in range(n_k))
    wp_knots = np.asarray(layout.speed_bounded_knots, dtype=np.int64)
    blur = problem.waypoint_v_blur
    if blur is not None and wp_knots.size:
        n_wp = wp_knots.size
        bounds = blur[np.asarray(layout.speed_bounded_waypoints, dtype=np.int64)]
        base = 4 * np.arange(n_wp)
        soc.add(
            np.concatenate([base, base + 1, base + 2, base + 3]),
            np.concatenate(
                [np.full(n_wp, sig), vcol[wp_knots, 0], vcol[wp_knots, 1], vcol[wp_knots, 2]]
            ),
            np.concatenate([bounds, np.ones(3 * n_wp)]),
            np.zeros(4 * n_wp),
            4 * n_wp,
        )
        cones.extend(clarabel.SecondOrderConeT(4) for _ in range(n_wp))
    if fixed_scale is None:
        # sigma^2 <= lambda  <=>  ||(2 sigma, lambda - 1)|| <= lambda + 1
        soc.add(
            np.array([0, 1, 2]),
            np.array([lam, sig, lam]),
            np.array([1.0, 2.0, 1.0]),
            np.array([1.0, 0.0, -1.0]),
            3,
        )
        cones.append(clarabel.SecondOrderConeT(3))

    parts = [zero.matrix(n_vars)]
    if nonneg.n_rows:
        parts.append(nonneg.matrix(n_vars))
    parts.append(soc.matrix(n_vars))
    a = sp.vstack([x[0] for x in parts], format="csc")
    b = np.concatenate([x[1] for x in parts])
    q = np.zeros(n_vars)
    if fixed_scale is None:
        q[lam] = 1.0
    return _Program(p=sp.csc_matrix((n_vars, n_vars)), q=q, a=a, b=b, cones=cones, n_vars=n_vars)


def _solve(program: _Program, time_limit_s: float | None) -> tuple[str, np.ndarray]:
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.max_iter = 200
    settings.iterative_refinement_enable = program.n_vars < REFINEMENT_MAX_VARS
    if time_limit_s is not None:
        settings.time_limit = max(time_limit_s, 1e-3)
    solver = clarabel.DefaultSolver(
        program.p, program.q, program.a, program.b, program.cones, settings
    )
    solution = solver.solve()
    return str(solution.status), np.asarray(solution.x, dtype=float)


def _decode(
    problem: PlanningProblem,
    layout: LegLayout,
    tau: np.ndarray,
    x: np.ndarray,
    scale: float,
    lam: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    m = layout.n_pieces
    v_scaled = x[2 : 2 + 3 * (m + 1)].reshape(m + 1, 3)
    a_scaled = x[2 + 3 * (m + 1) :].reshape(m, 3)
    dt = scale * tau
    thrust = a_scaled / lam - problem.gravity
    velocities = v_scaled / scale
    return dt, thrust, velocities


def polish(
    problem: PlanningProblem,
    layout: LegLayout,
    dt: FloatArray,
    *,
    time_limit_s: float | None = None,
) -> SocpResult:
    """The exactly feasible trajectory with the NLP's relative piece lengths.

    IPOPT stops at a tolerance; re-solving the convex problem with ``tau = dt_nlp`` moves the
    solution onto the constraint set (the scale comes out within a hair of 1), so IPOPT need
    not chase the last digits of feasibility through its slow tail.
    """
    tau = np.maximum(np.asarray(dt, dtype=float), 0.0)
    return solve_socp(
        problem,
        layout=layout,
        tau=tau,
        time_limit_s=time_limit_s,
        bisection_rtol=2e-3,
        first_scale=1.0 + 1e-6,
    )


_RETRY = {"MaxIterations", "InsufficientProgress", "NumericalError"}


@dataclass
class _Search:
    """One search for the smallest feasible scale: the fixed inputs and the solve count."""

    problem: PlanningProblem
    layout: LegLayout
    tau: FloatArray
    deadline: float | None
    started: float
    solves: int = 0

    def remaining(self) -> float | None:
        if self.deadline is None:
            return None
        left = self.deadline - time.perf_counter()
        if left <= 0.0:
            raise SocpFailed("time limit reached in the SOCP")
        return left

    def solve(
        self, fixed_scale: float | None, coefficient_scale: float = 1.0
    ) -> tuple[str, np.ndarray]:
        """One Clarabel solve: at a fixed scale, or the time-scaled program (``None``) with
        the drag coefficients taken at ``coefficient_scale``."""
        self.solves += 1
        if fixed_scale is None:
            return _solve(
                _build(self.problem, self.layout, self.tau, None, coefficient_scale),
                self.remaining(),
            )
        return _solve(_build(self.problem, self.layout, self.tau, fixed_scale), self.remaining())

    def result(self, x: np.ndarray, scale: float, lam: float, mode: str) -> SocpResult:
        dt, thrust, vel = _decode(self.problem, self.layout, self.tau, x, scale, lam)
        return SocpResult(
            self.layout,
            dt,
            thrust,
            vel,
            scale,
            self.solves,
            mode,
            time.perf_counter() - self.started,
        )

    def feasible(self, scale: float) -> np.ndarray | None:
        status, x = self.solve(scale)
        if status in _SOLVED:
            return x
        if status in _INFEASIBLE or status in _RETRY:
            return None
        raise SocpFailed(f"Clarabel: {status}")


def _scaled(search: _Search, first_scale: float) -> SocpResult:
    """From rest to rest: the time-scaled program, one solve without drag.

    With drag its coefficients depend on the scale: the scale the program returns, as a
    function of the scale its coefficients were taken at, converges linearly to the fixed
    point (ratio 0.25-0.45 measured), so two solves and Aitken's extrapolation find it, a third
    confirms it; one exact fixed-scale solve just above it makes the result feasible.
    """
    problem = search.problem
    iterates = [first_scale]
    for _ in range(1 if problem.drag_per_s == 0.0 else 2):
        status, x = search.solve(None, iterates[-1])
        if status not in _SOLVED:
            raise SocpFailed(f"Clarabel: {status}")
        lam = float(x[0])
        if problem.drag_per_s == 0.0:
            return search.result(x, math.sqrt(lam), lam, "scaled")
        iterates.append(math.sqrt(lam))
    s0, s1, s2 = iterates
    curvature = s2 - 2.0 * s1 + s0
    guess = s2 - (s2 - s1) ** 2 / curvature if abs(curvature) > 1e-12 * s2 else s2
    if not (math.isfinite(guess) and min(s1, s2) <= guess <= 2.0 * max(s1, s2)):
        guess = max(s1, s2)
    # one more scaled solve at the extrapolation takes the error down by the ratio again
    # (Aitken alone was 6e-4 short on the paper grid, the warm start's quality is IPOPT's
    # iteration count: 145 instead of 55 at 800 viewpoints with a scale 1.4e-3 too high)
    status, x = search.solve(None, guess)
    if status not in _SOLVED:
        raise SocpFailed(f"Clarabel: {status}")
    scale = max(guess, math.sqrt(float(x[0]))) * (1.0 + DRAG_FIXED_POINT_RTOL)
    growth = 1.0 + DRAG_FIXED_POINT_RTOL
    while True:
        status, x = search.solve(scale)
        if status in _SOLVED:
            return search.result(x, scale, scale * scale, "scaled+fixed")
        if status not in _INFEASIBLE and status not in _RETRY:
            raise SocpFailed(f"Clarabel: {status}")
        scale *= growth
        growth = min(growth * growth, 2.0)
        if scale > 1e4:
            raise SocpFailed("no feasible time scale up to 1e4 x the estimate")


def _bisection(search: _Search, first_scale: float, bisection_rtol: float) -> SocpResult:
    """A start or end in motion: bracket the smallest feasible fixed scale, then bisect."""
    hi, x_hi = first_scale, search.feasible(first_scale)
    lo = first_scale
    near = first_scale != 1.0  # a start from a polish: the scale is within a hair
    growth = 1.0 + 1e-3 if near else 2.0
    if x_hi is None:
        while x_hi is None:
            lo = hi
            hi *= growth
            growth = min(growth * growth, 2.0)
            if hi > 1e4:
                raise SocpFailed("no feasible time scale up to 1e4 x the estimate")
            x_hi = search.feasible(hi)
    else:
        lo = hi
        shrink = 1.0 - 1e-3 if near else 0.6
        while lo > 1e-3:
            lo *= shrink
            x_lo = search.feasible(lo)
            if x_lo is None:
                break
            hi, x_hi = lo, x_lo
    while hi - lo > bisection_rtol * hi:
        mid = 0.5 * (lo + hi)
        x_mid = search.feasible(mid)
        if x_mid is None:
            lo = mid
        else:
            hi, x_hi = mid, x_mid
    return search.result(x_hi, hi, hi * hi, "bisection")


def solve_socp(
    problem: PlanningProblem,
    *,
    switching_points: int | None = None,
    time_limit_s: float | None = None,
    bisection_rtol: float = 0.01,
    layout: LegLayout | None = None,
    tau: FloatArray | None = None,
    first_scale: float = 1.0,
) -> SocpResult:
    """The smallest-scale fixed-step trajectory; raises :class:`SocpFailed` if none is found.

    ``tau`` (piece lengths at scale 1) defaults to the per-leg phase estimates (ramp up,
    cruise, ramp down) spread over each leg's pieces (:func:`legs.piece_time_estimates`).
    """
    started = time.perf_counter()
    deadline = None if time_limit_s is None else started + time_limit_s
    if layout is None:
        layout = make_layout(problem, switching_points)
    if tau is None:
        tau = piece_time_estimates(problem, layout)
    search = _Search(problem, layout, tau, deadline, started)
    if not np.any(problem.v0) and not np.any(problem.v_end):
        return _scaled(search, first_scale)
    return _bisection(search, first_scale, bisection_rtol)
