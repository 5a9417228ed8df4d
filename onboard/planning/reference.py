"""The "limit" solver: the benchmark's yardstick for how fast a survey can be flown.

The planner flies K+1 constant-thrust pieces per leg. Refining each leg into 16 or more
free-duration pieces with ``|u| <= u_max`` lets the thrust direction turn almost
continuously and admits singular arcs on the velocity box, so its optimum is within a fraction
of a percent of the continuous minimum time. The benchmark divides the planner's time by
this one; it never flies.

The multiple-shooting NLP here (knot positions as variables, so legs of any number of pieces
fit) is shared with the bang-singular-bang baseline, which only swaps the thrust ball for an
acceleration box (:mod:`onboard.planning.baselines`); its piece dynamics are the planner's
own CasADi expressions (:func:`onboard.planning.nlp.piece_motion`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from onboard.planning.dynamics import ThrustBall, ThrustSet
from onboard.planning.legs import leg_piece_ranges
from onboard.planning.nlp import IpoptValue, piece_motion
from onboard.planning.problem import FloatArray, PlanningProblem
from onboard.planning.shooting import reshoot
from onboard.planning.trajectory import PiecewiseThrustTrajectory

DEFAULT_PIECES_PER_LEG = 16
# 1/s; see solve_shooting: costs ~1e-6 of the time, saves most of IPOPT's iterations.
DEFAULT_SPLIT_REGULARISATION = 1e-2
# IPOPT meets constraints only to its tolerance: the thrust ball, the velocity box and the
# waypoint speed bound are tightened by this relative margin, so the re-simulated trajectory
# passes the verifier's checks without clipping (which would perturb every piece).
_MARGIN = 1e-7
# Relative smoothing of the tilt cone's apex (see solve_shooting): the thrust stays inside
# the cone by 1e-2 u_max at a vertical thrust, by d^2 / (2 |u_xy|) ~ 1e-4 u_max on a tilted
# one (what the limit's time feels). At 1e-4 the apex's curvature stalled IPOPT.
_TILT_SMOOTHING = 1e-2
SHOOTING_IPOPT_OVERRIDES: dict[str, IpoptValue] = {}  # for experiments; empty by default
# With drag and the tilt cone IPOPT sometimes finds the limit's optimum within ~150
# iterations and then wanders off it for thousands more, one barrier oracle on one survey and
# the other on the next (measured: the paper grid converged only with "probing", the paper
# flight only with the default). The limit is a yardstick, not a flight: it tries both, then
# a monotone barrier, and keeps the first that converges. Problems without drag or cone keep
# the one setting their figures were measured with.
AIRFRAME_ATTEMPTS: tuple[dict[str, IpoptValue], ...] = (
    {},
    {"mu_oracle": "probing"},
    {"mu_strategy": "monotone", "mu_init": 1e-3},
)


class ReferenceSolveError(RuntimeError):
    """IPOPT did not converge; ``status`` is its return status."""

    def __init__(self, what: str, status: str, iterations: int) -> None:
        super().__init__(f"{what}: IPOPT ended with {status!r} after {iterations} iterations")
        self.status = status
        self.iterations = iterations


@dataclass(frozen=True)
class ShootingGuess:
    """Initial guess for the multiple-shooting NLP: M pieces, M + 1 knots."""

    dt: FloatArray  # (M,)
    thrust: FloatArray  # (M, 3)
    knot_positions: FloatArray  # (M + 1, 3)
    knot_velocities: FloatArray  # (M + 1, 3)
    waypoint_piece_index: tuple[int, ...]


@dataclass(frozen=True)
class ShootingResult:
    """The solved trajectory and how IPOPT got there."""

    trajectory: PiecewiseThrustTrajectory
    status: str
    iterations: int
    solve_time_s: float
    build_time_s: float


@dataclass(frozen=True)
class _Model:
    """The multiple-shooting NLP and its bounds, ``x`` as a (10, M) column-major matrix."""

    nlp: dict[str, ca.SX]
    lbx: FloatArray
    ubx: FloatArray
    lbg: FloatArray
    ubg: FloatArray
    x0: FloatArray


def _check_warm(problem: PlanningProblem, warm: PiecewiseThrustTrajectory) -> None:
    if len(warm.waypoint_piece_index) != problem.n_waypoints:
        raise ValueError(
            f"warm.waypoint_piece_index: has {len(warm.waypoint_piece_index)} entries, "
            f"the problem has {problem.n_waypoints} waypoints"
        )
    index = np.asarray(warm.waypoint_piece_index)
    if np.any(np.diff(index) <= 0):
        raise ValueError("warm.waypoint_piece_index: must be strictly increasing")
    if index[-1] != warm.n_pieces - 1:
        raise ValueError("warm.waypoint_piece_index: the last waypoint must end the trajectory")
    if index[0] == -1 and not problem.starts_on_first_waypoint:
        raise ValueError("warm.waypoint_piece_index: starts on waypoint 0 but the problem does not")
    if np.linalg.norm(warm.start_position - problem.r0) > 1e-6:
        raise ValueError("warm.start_position: differs from the problem's start position")
    if np.linalg.norm(warm.start_velocity - problem.v0) > 1e-6:
        raise ValueError("warm.start_velocity: differs from the problem's start velocity")


def _split_counts(leg_dt: FloatArray, pieces_per_leg: int) -> np.ndarray:
    """How many equal sub-pieces each warm piece of a leg becomes (sum ``pieces_per_leg``):
    one per non-empty piece, the spare ones in proportion to the pieces' durations."""
    nonempty = np.flatnonzero(leg_dt > 1e-12)
    counts = np.zeros(leg_dt.size, dtype=int)
    counts[nonempty] = 1
    spare = pieces_per_leg - nonempty.size
    if spare:
        share = leg_dt[nonempty] / float(np.sum(leg_dt)) * pieces_per_leg
        extra = np.floor(np.maximum(share - 1.0, 0.0)).astype(int)
        while extra.sum() > spare:
            extra[np.argmax(extra)] -= 1
        counts[nonempty] += extra
        left = spare - int(extra.sum())
        order = np.argsort(-(share - counts[nonempty]))
        for j in order[:left]:
            counts[nonempty[j]] += 1
    return counts


def refine_guess(warm: PiecewiseThrustTrajectory, pieces_per_leg: int) -> ShootingGuess:
    """Cut every leg of ``warm`` into ``pieces_per_leg`` pieces that fly the same path.

    A warm piece is split into equal sub-pieces with its own thrust, the sub-pieces shared
    among a leg's pieces in proportion to their durations, so the guess reproduces ``warm``
    exactly and starts IPOPT on a feasible point. Only a leg with more non-empty pieces than
    ``pieces_per_leg`` is resampled in equal steps (thrust at each step's midpoint).
    """
    if pieces_per_leg < 1:
        raise ValueError("pieces_per_leg: must be >= 1")
    dts: list[float] = []
    thrusts: list[FloatArray] = []
    wp_index: list[int] = [-1] if warm.waypoint_piece_index[0] == -1 else []
    for first, stop in leg_piece_ranges(warm.waypoint_piece_index):
        leg_dt = warm.dt[first:stop]
        leg_time = float(np.sum(leg_dt))
        if leg_time <= 0.0:
            raise ValueError(f"warm: leg ending at piece {stop - 1} has zero duration")
        if np.count_nonzero(leg_dt > 1e-12) <= pieces_per_leg:
            counts = _split_counts(leg_dt, pieces_per_leg)
            for k in np.flatnonzero(counts):
                dts += [float(leg_dt[k]) / counts[k]] * int(counts[k])
                thrusts += [warm.thrust[first + k]] * int(counts[k])
        else:
            step = leg_time / pieces_per_leg
            mids = float(warm.knot_times[first]) + step * (np.arange(pieces_per_leg) + 0.5)
            piece = np.clip(
                np.searchsorted(warm.knot_times, mids, side="right") - 1, first, stop - 1
            )
            dts += [step] * pieces_per_leg
            thrusts += [warm.thrust[k] for k in piece]
        wp_index.append(len(dts) - 1)
    dt = np.asarray(dts)
    knot_t = np.concatenate(([0.0], np.cumsum(dt)))
    # The refined knots fall inside warm's pieces; sampling warm there is exact.
    knot_t = knot_t * (warm.duration / knot_t[-1])
    states = warm.sample(knot_t)
    return ShootingGuess(
        dt=dt,
        thrust=np.asarray(thrusts),
        knot_positions=states.position,
        knot_velocities=states.velocity,
        waypoint_piece_index=tuple(wp_index),
    )


def _rows(
    expr: ca.SX, lower: float | FloatArray, upper: float | FloatArray, n: int
) -> tuple[ca.SX, FloatArray, FloatArray]:
    return expr, np.broadcast_to(lower, (1, n)), np.broadcast_to(upper, (1, n))


def _constraints(
    problem: PlanningProblem, guess: ShootingGuess, thrust_set: ThrustSet, x: ca.SX
) -> tuple[ca.SX, FloatArray, FloatArray]:
    """Dynamics defects, the thrust ball and tilt cone, the horizontal speed norm (per piece,
    interleaved so the Jacobian is banded), then the waypoint speed cones."""
    m = x.shape[1]
    dt, u, r, v = x[0, :], x[1:4, :], x[4:7, :], x[7:10, :]
    r_prev = ca.horzcat(ca.DM(problem.r0), r[:, : m - 1]) if m > 1 else ca.DM(problem.r0)
    v_prev = ca.horzcat(ca.DM(problem.v0), v[:, : m - 1]) if m > 1 else ca.DM(problem.v0)
    acc = u + ca.repmat(ca.DM(np.asarray(problem.gravity, dtype=float)), 1, m)
    (p1, p2), (w1, w2) = piece_motion(
        problem.drag_per_s, dt, v_prev, acc, drag=problem.drag_per_s > 0.0
    )
    rows = [
        (r - r_prev - p1 - p2, np.zeros((3, m)), np.zeros((3, m))),
        (v - w1 - w2, np.zeros((3, m)), np.zeros((3, m))),
    ]
    if isinstance(thrust_set, ThrustBall):
        rows.append(_rows(ca.sum1(u * u), -np.inf, (thrust_set.u_max * (1.0 - _MARGIN)) ** 2, m))
        if thrust_set.tan_tilt is not None:
            # the cone as the convex sqrt(|u_xy|^2 + d^2) <= tan (-u_z), d a hair of u_max:
            # the difference-of-squares form is not convex and IPOPT wandered for thousands
            # of iterations on it (measured on the paper grid at 16 N/kg, 45 deg)
            smooth = (_TILT_SMOOTHING * thrust_set.u_max) ** 2
            cone = (
                ca.sqrt(ca.sum1(u[:2, :] * u[:2, :]) + smooth)
                + thrust_set.tan_tilt * (1.0 - _MARGIN) * u[2, :]
            )
            rows.append(_rows(cone, -np.inf, 0.0, m))
    if problem.v_max_horizontal is not None:
        limit = (problem.v_max_horizontal * (1.0 - _MARGIN)) ** 2
        rows.append(_rows(ca.sum1(v[:2, :] * v[:2, :]), -np.inf, limit, m))
    g_expr = ca.vec(ca.vertcat(*(row[0] for row in rows)))
    lbg = [np.vstack([row[1] for row in rows]).reshape(-1, order="F")]
    ubg = [np.vstack([row[2] for row in rows]).reshape(-1, order="F")]
    wp_knots = [k for k in guess.waypoint_piece_index if k >= 0]
    blur = problem.waypoint_v_blur
    if blur is not None and wp_knots:
        wp_of_knot = [i for i, k in enumerate(guess.waypoint_piece_index) if k >= 0]
        v_wp = v[:, wp_knots]
        g_expr = ca.vertcat(g_expr, ca.sum1(v_wp * v_wp).T)
        lbg.append(np.full(len(wp_knots), -np.inf))
        ubg.append((blur[wp_of_knot] * (1.0 - _MARGIN)) ** 2)
    return g_expr, np.concatenate(lbg), np.concatenate(ubg)


def _bounds(
    problem: PlanningProblem, guess: ShootingGuess, thrust_set: ThrustSet
) -> tuple[FloatArray, FloatArray]:
    """Variable bounds as (10, M) arrays: durations, the thrust box, the velocity box, and
    the waypoints and the end velocity pinned on their knots."""
    m = int(guess.dt.shape[0])
    lbx = np.full((10, m), -np.inf)
    ubx = np.full((10, m), np.inf)
    lbx[0, :] = 0.0
    lbx[7:10, :] = (problem.velocity_lower * (1.0 - _MARGIN))[:, None]
    ubx[7:10, :] = (problem.velocity_upper * (1.0 - _MARGIN))[:, None]
    # An axis whose acceleration is pinned to zero (a box of zero width) already holds its
    # position and velocity through the dynamics; pinning them again at the waypoints
    # would make the constraints redundant and the Jacobian rank-deficient.
    free = np.ones(3, dtype=bool)
    if isinstance(thrust_set, ThrustBall):
        lbx[1:4, :] = -thrust_set.u_max
        ubx[1:4, :] = thrust_set.u_max
        if thrust_set.min_thrust_up > 0.0:
            ubx[3, :] = -thrust_set.min_thrust_up
        elif thrust_set.tan_tilt is not None:
            ubx[3, :] = 0.0  # the tilt cone's upper nappe
    else:
        half = np.asarray(thrust_set.half_width, dtype=float)
        g = np.asarray(problem.gravity, dtype=float)
        lbx[1:4, :] = (-half - g)[:, None]
        ubx[1:4, :] = (half - g)[:, None]
        free = half > 0.0
    rows_r = 4 + np.flatnonzero(free)
    rows_v = 7 + np.flatnonzero(free)
    for i, k in enumerate(guess.waypoint_piece_index):
        if k >= 0:
            lbx[rows_r, k] = problem.waypoints[i, free]
            ubx[rows_r, k] = problem.waypoints[i, free]
    lbx[rows_v, m - 1] = problem.v_end[free]
    ubx[rows_v, m - 1] = problem.v_end[free]
    return lbx, ubx


def _objective(guess: ShootingGuess, dt: ca.SX, split_regularisation: float) -> ca.SX:
    """Total time, plus the split regulariser within each leg (see :func:`solve_shooting`)."""
    m = int(guess.dt.shape[0])
    objective = ca.sum2(dt)
    if split_regularisation > 0.0 and m > 1:
        within_leg = np.ones(m - 1)
        for first, _ in leg_piece_ranges(guess.waypoint_piece_index):
            if first > 0:
                within_leg[first - 1] = 0.0
        step = dt[1:] - dt[: m - 1]
        objective = objective + split_regularisation * ca.sum2(ca.DM(within_leg).T * step * step)
    return objective


def _model(
    problem: PlanningProblem,
    guess: ShootingGuess,
    thrust_set: ThrustSet,
    split_regularisation: float,
) -> _Model:
    """Knot states are decision variables, interleaved per piece as ``[dt, u, r+, v+]`` so
    the KKT matrix is banded; waypoints, the end velocity and the boxes are variable bounds."""
    m = int(guess.dt.shape[0])
    x = ca.SX.sym("x", 10, m)
    g_expr, lbg, ubg = _constraints(problem, guess, thrust_set, x)
    lbx, ubx = _bounds(problem, guess, thrust_set)
    x0 = np.vstack(
        (guess.dt[None, :], guess.thrust.T, guess.knot_positions[1:].T, guess.knot_velocities[1:].T)
    )
    nlp = {"x": ca.vec(x), "f": _objective(guess, x[0, :], split_regularisation), "g": g_expr}
    return _Model(nlp, lbx, ubx, lbg, ubg, np.clip(x0, lbx, ubx))


def _ipopt_options(
    tol: float, max_iter: int, overrides: dict[str, IpoptValue] | None
) -> dict[str, dict[str, IpoptValue] | bool]:
    ipopt: dict[str, IpoptValue] = {
        "tol": tol,
        "constr_viol_tol": 1e-9,
        # The time converges long before the multipliers do (the optimum's piece
        # splits are not unique, so the reduced Hessian is singular): stop once the
        # time has stopped moving. The re-shoot absorbs the looser constraint
        # tolerance, the thrust and speed margins the 1e-7.
        "acceptable_tol": 1e-5,
        "acceptable_constr_viol_tol": 1e-7,
        "acceptable_obj_change_tol": 1e-8,
        "acceptable_iter": 10,
        "max_iter": max_iter,
        "print_level": 0,
        "sb": "yes",
        "mu_strategy": "adaptive",
        "linear_solver": "mumps",
    }
    ipopt.update(overrides or {})
    ipopt.update(SHOOTING_IPOPT_OVERRIDES)
    return {"ipopt": ipopt, "print_time": False}


def _reshot_solution(
    problem: PlanningProblem,
    guess: ShootingGuess,
    thrust_set: ThrustSet,
    x: FloatArray,
) -> PiecewiseThrustTrajectory:
    """IPOPT's ``[dt, u, r, v]`` columns, one per piece of ``guess``, as a trajectory.

    The thrust constraints were tightened by _MARGIN, so IPOPT's thrust needs no clipping
    (clipping every piece would perturb them all and the errors would add up in flight);
    the re-shoot lands each leg on its waypoint at the NLP's velocity.
    """
    xs = x.reshape(10, int(guess.dt.shape[0]), order="F")
    dt_opt = np.maximum(xs[0], 0.0)
    leg_end_v = np.array(
        [xs[7:10, stop - 1] for _, stop in leg_piece_ranges(guess.waypoint_piece_index)]
    )
    u_opt = reshoot(
        problem, dt_opt, xs[1:4].T.copy(), guess.waypoint_piece_index, leg_end_v, thrust_set
    )
    return PiecewiseThrustTrajectory(
        start_position=problem.r0.copy(),
        start_velocity=problem.v0.copy(),
        dt=dt_opt,
        thrust=u_opt,
        waypoint_piece_index=guess.waypoint_piece_index,
        gravity=np.asarray(problem.gravity, dtype=float).copy(),
        drag_per_s=problem.drag_per_s,
    )


def solve_shooting(
    problem: PlanningProblem,
    guess: ShootingGuess,
    thrust_set: ThrustSet,
    *,
    what: str = "shooting NLP",
    max_iter: int = 3000,
    tol: float = 1e-8,
    split_regularisation: float = 0.0,
    ipopt_options: dict[str, IpoptValue] | None = None,
) -> ShootingResult:
    """Minimise the total time of the multiple-shooting problem with free piece durations.

    Only the dynamics, the thrust ball and the waypoint speed cones are constraints; the rest
    are variable bounds (:func:`_model`).

    ``split_regularisation`` (1/s) adds ``eps * sum (dt[k+1] - dt[k])^2`` within each leg.
    With many pieces per leg the time optimum is not unique (neighbouring pieces of equal
    thrust may trade duration freely), IPOPT then crawls along the flat directions; the term
    picks the even split. It costs the time ``eps`` times a sum of squared steps: measured
    3e-6 relative at 1e-2 on 12 800 pieces, where it cut IPOPT from 450 to 34 iterations.
    """
    t_build = time.perf_counter()
    model = _model(problem, guess, thrust_set, split_regularisation)
    solver = ca.nlpsol("shooting", "ipopt", model.nlp, _ipopt_options(tol, max_iter, ipopt_options))
    build_time = time.perf_counter() - t_build
    t_solve = time.perf_counter()
    sol = solver(
        x0=model.x0.reshape(-1, order="F"),
        lbx=model.lbx.reshape(-1, order="F"),
        ubx=model.ubx.reshape(-1, order="F"),
        lbg=model.lbg,
        ubg=model.ubg,
    )
    solve_time = time.perf_counter() - t_solve
    stats = solver.stats()
    status = str(stats.get("return_status", "unknown"))
    iterations = int(stats.get("iter_count", -1))
    if status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
        raise ReferenceSolveError(what, status, iterations)
    trajectory = _reshot_solution(problem, guess, thrust_set, np.asarray(sol["x"]))
    return ShootingResult(trajectory, status, iterations, solve_time, build_time)


def limit_result(
    problem: PlanningProblem,
    warm: PiecewiseThrustTrajectory,
    pieces_per_leg: int = DEFAULT_PIECES_PER_LEG,
    *,
    max_iter: int = 3000,
    split_regularisation: float = DEFAULT_SPLIT_REGULARISATION,
) -> ShootingResult:
    """The near-continuous minimum-time trajectory, refined from the planner's ``warm``, with
    IPOPT's status, iterations and timings.

    The guess reproduces ``warm`` exactly, so IPOPT starts on a feasible point and improves
    on it (up to the split regulariser's ~1e-6); a limit slower than ``warm`` is returned as
    it is (never swapped for ``warm``) so that the benchmark shows it.
    """
    if pieces_per_leg < 16:
        raise ValueError("pieces_per_leg: the limit needs at least 16 pieces per leg")
    _check_warm(problem, warm)
    guess = refine_guess(warm, pieces_per_leg)
    attempts = AIRFRAME_ATTEMPTS if problem.has_airframe else ({},)
    failure: ReferenceSolveError | None = None
    for options in attempts:
        try:
            return solve_shooting(
                problem,
                guess,
                ThrustBall.of(problem),
                what="limit solution",
                max_iter=max_iter,
                split_regularisation=split_regularisation,
                ipopt_options=options,
            )
        except ReferenceSolveError as exc:
            failure = exc
    assert failure is not None
    raise failure


def _independent_starts(problem: PlanningProblem) -> list[tuple[str, PiecewiseThrustTrajectory]]:
    """Starts that owe nothing to the planner: stopping on every viewpoint, and the
    bang-singular-bang baseline's optimum (each axis bang-bang in its own box)."""
    from onboard.planning.baselines import bang_singular_bang  # baselines builds on this module
    from onboard.planning.stopgo import stop_and_go

    starts: list[tuple[str, PiecewiseThrustTrajectory]] = []
    for name, make in (("stop-and-go", stop_and_go), ("bang-singular-bang", bang_singular_bang)):
        try:
            starts.append((name, make(problem)))
        except (ValueError, ReferenceSolveError):
            continue  # a baseline the problem does not admit is no start
    return starts


def best_limit(
    problem: PlanningProblem,
    warm: PiecewiseThrustTrajectory | None,
    pieces_per_leg: int = DEFAULT_PIECES_PER_LEG,
    *,
    max_iter: int = 3000,
) -> tuple[str, ShootingResult]:
    """The shortest verified limit over several starts, and the start it came from.

    :func:`limit_result` refines a start, so from the planner's own plan it inherits the
    planner's basin and would call it the limit. This also refines from starts that do not
    come from the planner (:func:`_independent_starts`) and keeps the fastest trajectory the
    verifier accepts, so the benchmark's yardstick sees a better basin where one exists.
    """
    from onboard.planning.verify import verify  # the verifier judges every result

    starts = _independent_starts(problem)
    if warm is not None:
        starts.insert(0, ("planner", warm))
    best: tuple[str, ShootingResult] | None = None
    failures: list[str] = []
    for name, start in starts:
        try:
            result = limit_result(problem, start, pieces_per_leg, max_iter=max_iter)
        except ReferenceSolveError as exc:
            failures.append(f"{name}: {exc}")
            continue
        if not verify(problem, result.trajectory).ok:
            failures.append(f"{name}: the limit failed verification")
            continue
        if best is None or result.trajectory.duration < best[1].trajectory.duration:
            best = (name, result)
    if best is None:
        raise ReferenceSolveError("best limit: " + "; ".join(failures), "no verified start", 0)
    return best
