"""``plan(problem) -> Plan``: SOCP warm start, NLP, fallbacks, and the verifier's word.

Order of attempts (each one re-shot exactly and verified; the first verified NLP wins):

0. ``nlp-lanes``: a survey with :data:`~onboard.planning.lane_plan.LANES_MIN_CUTS` or more
   mid-lane viewpoints (two thirds of that with the airframe model) is cut there, at the
   lanes' periodic velocity, into a few short problems, each planned by the steps below
   (:mod:`onboard.planning.lane_plan`); at 800 viewpoints 0.2-0.6 s instead of 1.1-4.6 s.
   Where a short problem finds no NLP plan or the stitched plan does not verify, the whole
   problem goes on to step 1.
1. ``nlp-ball``: free steps, ``|u| <= u_max``. Measured against the 16-pieces-per-leg limit
   it is within 1e-5 on lawnmowers where ``v_max`` binds, where the paper's sphere
   ``|u| = u_max`` is 0.2-0.9 % slower (a cruise piece needs ``u = -g``, inside the ball);
   wherever the sphere is optimal, the ball's optimum lies on it anyway.
2. ``nlp-sphere``: the paper's ``|u| = u_max``, a different landscape for IPOPT.
3. ``nlp-ball-K{2K+1}``: every piece split in two (an exact warm start), more freedom.
4. the SOCP trajectory (feasible, slower), then stop-and-go (closed form, always feasible).

A verified ``nlp-ball`` answer of a short path with turns is refined once with
every piece split in two (:data:`REFINE_MAX_ITERATIONS`); a long level survey under tight
vertical bounds warm-starts from an SOCP inside a reduced vertical box
(:func:`warm_start_problem`).

A trajectory that fails verification never leaves this module.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from onboard.planning.dynamics import ThrustBall, propagate
from onboard.planning.lane_parts import WarmSlice
from onboard.planning.lane_plan import ShortPlan, plan_by_lanes
from onboard.planning.lanes import tightened
from onboard.planning.legs import LegLayout, make_layout
from onboard.planning.nlp import (
    PROBING_MIN_LEGS,
    NlpResult,
    WarmStart,
    prepare_solver,
    solve_nlp,
    solver_features,
)
from onboard.planning.problem import (
    MERGE_TOLERANCE_M,
    FloatArray,
    PlanningProblem,
    check_switching_points,
)
from onboard.planning.shooting import reshoot
from onboard.planning.socp import SocpFailed, SocpResult, polish, solve_socp
from onboard.planning.stopgo import stop_and_go
from onboard.planning.trajectory import PiecewiseThrustTrajectory
from onboard.planning.verify import VerificationReport, verify

# The warm start of a long level survey flies within this fraction of the vertical speed box.
# The SOCP's minimum time dives and climbs between viewpoints to borrow thrust, riding the
# vertical bounds on hundreds of knots; IPOPT starts there with those bounds active
# (bound_push 1e-6) in a pattern that is not the NLP's, and an interior-point method takes
# an iteration or more per bound it must leave. Measured on the daemon's 800-viewpoint job
# (v_max_up 3 / v_max_down 1.5): 233 IPOPT iterations from the full box, 46 from a third of
# it, for the same time (2164.951 s against 2164.940 s); 2 lanes x 20 viewpoints 279 -> 23,
# one lane of 40 98 -> 22, 1 km^2 at 80 m without v_blur 153 -> 127, 1 km^2 with PX4's
# airframe 66 -> 52 (at a fraction of 0.33). It is no cure everywhere: the daemon's job
# without v_blur went 72 -> 103, and on a dozen legs it did not pay (the paper's grid
# 55 -> 65), so it applies from PROBING_MIN_LEGS legs on, only to level surveys, where no
# leg needs the vertical box to reach its waypoint, and only where a vertical bound is
# tighter than v_max (1 km^2 with a vertical box of v_max: 21 -> 26).
WARM_START_VERTICAL_FRACTION = 1.0 / 3.0

# A short problem's NLP answer is refined once with every piece split in two
# (K -> 2K + 1, an exact warm start): sharp turns want the thrust to turn within a leg.
# Measured: zigzags of +-90/150/170 deg at v_blur 2 0.71 / 0.57 / 0.53 % faster (to within
# 0.2 % of the independent-start limit), the paper's grid and flight 0.17 / 0.24 %, in 10-67
# IPOPT iterations (33-156 ms). A straight lane gained nothing for 80 iterations (10
# viewpoints: 0.085 -> 0.130 s), so only a path with a turn of REFINE_MIN_TURN_DEG or more
# is refined. With the airframe model (drag, tilt cone) it takes 231-242 iterations (0.5-0.7
# s in all) for 0.23-0.27 %: PX4 SIH's paper grid and flight 1.0027 -> 1.0004 / 1.0001 of the
# independent-start limit, which an 80-iteration cap cut off; hence its own cap. Since the
# NLP's plateau stop (nlp.PLATEAU) those refinements end after 92-214 iterations; the cap
# stays as the bound on a refinement that wanders.
REFINE_MAX_ITERATIONS = 80
REFINE_MAX_ITERATIONS_AIRFRAME = 300
REFINE_MIN_TURN_DEG = 45.0

Method = Literal["nlp", "socp", "bangbang"]
METHODS: tuple[str, ...] = ("nlp", "socp", "bangbang")


class PlanningFailed(RuntimeError):
    """No verified trajectory exists at all (not even the closed-form fallback)."""


@dataclass(frozen=True)
class Plan:
    """A verified trajectory and the story of how it was found."""

    trajectory: PiecewiseThrustTrajectory
    # "nlp-lanes", "nlp-ball", "nlp-sphere", "nlp-ball-K7", "socp", "bangbang", "stop-and-go"
    method: str
    status: str  # "optimal", "fallback", "time_limit"
    reason: str
    notes: tuple[str, ...]
    timings_s: dict[str, float]
    ipopt_iterations: int
    verification: VerificationReport
    problem: PlanningProblem = field(repr=False)

    @property
    def duration_s(self) -> float:
        return self.trajectory.duration


@dataclass
class _Attempts:
    """Mutable bookkeeping while plan() works through its options."""

    started: float
    deadline: float | None
    time_limit_s: float | None
    failures: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=lambda: {"socp": 0.0, "nlp": 0.0})
    iterations: int = 0
    timed_out: bool = False
    refine: bool = True  # the K = 2K + 1 refinement of a short path's answer (_refine)
    socp_scale: float | None = None  # the warm start's time scale, once solved

    @classmethod
    def starting(cls, time_limit_s: float | None) -> _Attempts:
        if time_limit_s is not None and not time_limit_s > 0.0:
            raise ValueError("time_limit_s must be > 0 (or None)")
        started = time.perf_counter()
        return cls(started, None if time_limit_s is None else started + time_limit_s, time_limit_s)

    def remaining(self) -> float | None:
        if self.deadline is None:
            return None
        return self.deadline - time.perf_counter()

    def out_of_time(self) -> bool:
        left = self.remaining()
        return left is not None and left <= 0.0

    def plan(
        self,
        problem: PlanningProblem,
        notes: list[str],
        found: tuple[str, _Verified, str, str],
    ) -> Plan:
        """The :class:`Plan` of ``found`` (method reached, verified trajectory, status, reason)."""
        name, (trajectory, report), status, reason = found
        self.timings["total"] = time.perf_counter() - self.started
        return Plan(
            trajectory=trajectory,
            method=name,
            status=status,
            reason=reason,
            notes=tuple(notes),
            timings_s=dict(self.timings),
            ipopt_iterations=self.iterations,
            verification=report,
            problem=problem,
        )


def _trajectory(
    problem: PlanningProblem,
    layout: LegLayout,
    dt: FloatArray,
    thrust: FloatArray,
    knot_velocities: FloatArray,
) -> PiecewiseThrustTrajectory:
    per = layout.pieces_per_leg
    leg_end_v = np.asarray(knot_velocities)[per::per]
    u = reshoot(problem, dt, thrust, layout.waypoint_piece_index, leg_end_v, ThrustBall.of(problem))
    return PiecewiseThrustTrajectory(
        problem.r0,
        problem.v0,
        np.asarray(dt, dtype=float),
        u,
        layout.waypoint_piece_index,
        problem.gravity,
        drag_per_s=problem.drag_per_s,
    )


def _finish_nlp(
    problem: PlanningProblem,
    layout: LegLayout,
    result: NlpResult,
    attempts: _Attempts,
    notes: list[str],
) -> tuple[PiecewiseThrustTrajectory, VerificationReport]:
    """Re-shoot IPOPT's pieces and verify; if that fails, polish onto the constraint set.

    The polish (one convex solve with the NLP's relative piece lengths) absorbs whatever
    IPOPT's tolerance left over, at the price of a Clarabel solve, so it runs only when the
    direct re-shoot does not verify.
    """
    trajectory = _trajectory(problem, layout, result.dt, result.thrust, result.knot_velocities)
    report = verify(problem, trajectory)
    if report.ok:
        return trajectory, report
    t0 = time.perf_counter()
    try:
        polished = polish(problem, layout, result.dt, time_limit_s=attempts.remaining())
    except SocpFailed as exc:
        notes.append(f"re-shoot failed verification and the polish failed too ({exc})")
        return trajectory, report
    finally:
        attempts.timings["polish"] = attempts.timings.get("polish", 0.0) + (
            time.perf_counter() - t0
        )
    polished_traj = _trajectory(
        problem, layout, polished.dt, polished.thrust, polished.knot_velocities
    )
    polished_report = verify(problem, polished_traj)
    if polished_report.ok:
        notes.append(f"polished onto the constraint set (scale {polished.scale:.7f})")
        return polished_traj, polished_report
    return trajectory, report


def _split(
    layout: LegLayout, problem: PlanningProblem, socp: SocpResult
) -> tuple[LegLayout, FloatArray, FloatArray, FloatArray]:
    """Every piece halved: the same motion with twice the pieces (K -> 2K + 1)."""
    finer = make_layout(problem, 2 * layout.pieces_per_leg - 1)
    dt = np.repeat(socp.dt / 2.0, 2)
    thrust = np.repeat(socp.thrust, 2, axis=0)
    _, velocities = propagate(
        problem.drag_per_s, dt, problem.r0, problem.v0, thrust + problem.gravity
    )
    return finer, dt, thrust, velocities


def _fallback(
    problem: PlanningProblem,
    attempts: _Attempts,
    socp: _SocpFallback | None,
    notes: list[str],
) -> tuple[str, PiecewiseThrustTrajectory, VerificationReport]:
    """The faster verified one of the SOCP's trajectory and stop-and-go.

    The SOCP is not always the faster: from a start moving fast away from the first
    viewpoint its fixed-step time scale came out at 153 s where stop-and-go flies 18.6 s
    (the NLP 14.7 s), and a fallback must not be the worse of two verified answers.
    """
    socp_traj = None if socp is None else socp.get()
    why: list[str] = []
    stopgo: _Verified | None = None
    try:
        trajectory = stop_and_go(problem)
    except ValueError as exc:
        why.append(f"stop-and-go: {exc}")
    else:
        report = verify(problem, trajectory)
        if report.ok:
            stopgo = (trajectory, report)
        else:
            why.extend("stop-and-go: " + f for f in report.failures)
    if socp_traj is not None and (stopgo is None or socp_traj[0].duration <= stopgo[0].duration):
        return "socp", socp_traj[0], socp_traj[1]
    if stopgo is None:
        raise PlanningFailed("no verified trajectory: " + "; ".join([*attempts.failures, *why]))
    if socp_traj is not None:
        notes.append(
            f"stop-and-go ({stopgo[0].duration:.3f} s) is faster than the SOCP's "
            f"{socp_traj[0].duration:.3f} s"
        )
    return "stop-and-go", stopgo[0], stopgo[1]


_Verified = tuple[PiecewiseThrustTrajectory, VerificationReport]


def warm_start_problem(problem: PlanningProblem) -> PlanningProblem:
    """The problem the SOCP warm start solves: on a long level survey under vertical bounds
    tighter than ``v_max``, a vertical box of :data:`WARM_START_VERTICAL_FRACTION` of the
    problem's (tighter, so its trajectory is a feasible fallback for the problem itself);
    otherwise the problem."""
    altitudes = np.append(problem.waypoints[:, 2], problem.r0[2])
    level = float(np.ptp(altitudes)) < MERGE_TOLERANCE_M
    tight = min(problem.v_up, problem.v_down) < problem.v_max
    if not (level and tight) or make_layout(problem).n_legs < PROBING_MIN_LEGS:
        return problem
    return replace(
        problem,
        v_max_up=WARM_START_VERTICAL_FRACTION * problem.v_up,
        v_max_down=WARM_START_VERTICAL_FRACTION * problem.v_down,
    )


@dataclass
class _SocpFallback:
    """The SOCP's trajectory, re-shot and verified when first asked for.

    It is the first fallback and the yardstick an NLP answer must not be slower than, but a
    verified NLP answer no slower than the SOCP's own duration (its piece lengths, which the
    re-shoot keeps) needs neither: at 800 viewpoints the re-shoot and verification cost
    ~0.05-0.09 s that most plans never use.
    """

    problem: PlanningProblem
    socp: SocpResult | None
    attempts: _Attempts
    _checked: bool = False
    _verified: _Verified | None = None

    def get(self) -> _Verified | None:
        if self._checked or self.socp is None:
            return self._verified
        self._checked = True
        t0 = time.perf_counter()
        socp = self.socp
        trajectory = _trajectory(
            self.problem, socp.layout, socp.dt, socp.thrust, socp.knot_velocities
        )
        report = verify(self.problem, trajectory)
        if report.ok:
            self._verified = (trajectory, report)
        else:
            self.attempts.failures.append(
                "socp: verification failed: " + "; ".join(report.failures)
            )
        self.attempts.timings["socp"] += time.perf_counter() - t0
        return self._verified


def _warm_start(
    problem: PlanningProblem, attempts: _Attempts, notes: list[str], *, for_nlp: bool
) -> tuple[SocpResult | None, _SocpFallback]:
    """The SOCP and its trajectory as a fallback (verified when first used). Only a warm
    start for the NLP keeps a vertical reserve (:func:`warm_start_problem`); the SOCP as a
    method of its own flies the problem's full box."""
    socp: SocpResult | None = None
    t0 = time.perf_counter()
    try:
        socp = solve_socp(
            warm_start_problem(problem) if for_nlp else problem, time_limit_s=attempts.remaining()
        )
    except SocpFailed as exc:
        attempts.failures.append(f"socp: {exc}")
        attempts.timed_out = attempts.out_of_time()
    attempts.timings["socp"] = time.perf_counter() - t0
    if socp is not None:
        attempts.socp_scale = socp.scale
        notes.append(f"socp: {socp.mode}, {socp.solves} Clarabel solve(s), scale {socp.scale:.4g}")
    return socp, _SocpFallback(problem, socp, attempts)


def _nlp_chain(
    problem: PlanningProblem,
    socp: SocpResult,
    fallback: _SocpFallback,
    attempts: _Attempts,
    notes: list[str],
) -> tuple[str, _Verified] | None:
    """The NLP attempts in order (module docstring); the first verified one that is not
    slower than the SOCP wins."""
    layout = socp.layout
    socp_s = float(np.sum(socp.dt))
    ball, sphere = ThrustBall.of(problem), ThrustBall.of(problem, sphere=True)
    chain: list[tuple[str, ThrustBall, bool]] = [
        ("nlp-ball", ball, False),
        ("nlp-sphere", sphere, False),
        (f"nlp-ball-K{2 * layout.pieces_per_leg - 1}", ball, True),
    ]
    for name, thrust_set, finer in chain:
        if attempts.out_of_time():
            attempts.timed_out = True
            return None
        if finer:
            lay, dt, thrust, vel = _split(layout, problem, socp)
        else:
            lay, dt, thrust, vel = layout, socp.dt, socp.thrust, socp.knot_velocities
        result = solve_nlp(
            problem,
            lay,
            WarmStart(dt, thrust, vel),
            thrust_set=thrust_set,
            time_limit_s=attempts.remaining(),
        )
        attempts.iterations += result.iterations
        attempts.timings["nlp_build"] = attempts.timings.get("nlp_build", 0.0) + result.build_time_s
        if not result.success:
            attempts.failures.append(f"{name}: IPOPT {result.return_status}")
            if result.return_status == "Maximum_WallTime_Exceeded":
                attempts.timed_out = True
                return None
            continue
        trajectory, report = _finish_nlp(problem, lay, result, attempts, notes)
        if not report.ok:
            attempts.failures.append(f"{name}: verification failed: " + "; ".join(report.failures))
            continue
        if trajectory.duration > socp_s * (1.0 + 1e-6) and fallback.get() is not None:
            attempts.failures.append(
                f"{name}: {trajectory.duration:.3f} s, slower than the SOCP's {socp_s:.3f} s"
            )
            continue
        notes.append(f"{name}: IPOPT {result.return_status}, {result.iterations} iterations")
        if name == "nlp-ball" and attempts.refine:
            return name, _refine(problem, lay, (trajectory, report), attempts, notes)
        return name, (trajectory, report)
    return None


def _by_lanes(problem: PlanningProblem, attempts: _Attempts, notes: list[str]) -> _Verified | None:
    """The survey cut at its mid-lane viewpoints (:mod:`onboard.planning.lane_plan`), each
    short problem planned by :func:`_attempt` itself; None where that does not apply, or
    (and why, in the failures) does not verify."""
    t0 = time.perf_counter()
    found = plan_by_lanes(
        tightened(problem),
        lambda sub: _segment(sub, attempts),
        lambda exact, warm: _segment_exact(exact, warm, attempts),
    )
    if found is None:
        return None
    attempts.timings["lanes"] = time.perf_counter() - t0
    if isinstance(found, str):
        attempts.failures.append(f"nlp-lanes: {found}")
        return None
    report = verify(problem, found.trajectory)
    if not report.ok:
        attempts.failures.append("nlp-lanes: verification failed: " + "; ".join(report.failures))
        return None
    notes.append(
        f"nlp-lanes: {found.cuts} mid-lane viewpoints at the periodic velocity of "
        f"{found.lanes} lane(s), {found.solves} short problem(s) solved"
    )
    return found.trajectory, report


def _segment(sub: PlanningProblem, attempts: _Attempts) -> ShortPlan | None:
    """One short problem of :func:`_by_lanes` within what is left of the time: its NLP
    plan, or None where only a fallback was found."""
    if attempts.out_of_time():
        attempts.timed_out = True
        return None
    inner = replace(_Attempts.starting(attempts.remaining()), refine=False)
    try:
        name, (trajectory, _), status, _ = _attempt(sub, "nlp", inner, [], by_lanes=False)
    except PlanningFailed:
        return None
    finally:
        attempts.iterations += inner.iterations
        for key, seconds in inner.timings.items():
            attempts.timings[key] = attempts.timings.get(key, 0.0) + seconds
        attempts.timed_out = attempts.timed_out or inner.timed_out
    if not (name.startswith("nlp") and status == "optimal"):
        return None
    return ShortPlan(trajectory, inner.socp_scale)


def _segment_exact(
    exact: PlanningProblem, warm: WarmSlice, attempts: _Attempts
) -> PiecewiseThrustTrajectory | None:
    """The NLP of one segment held at its cuts' velocities, from the warm slice; its
    re-shot trajectory if that verifies."""
    if attempts.out_of_time():
        attempts.timed_out = True
        return None
    t0 = time.perf_counter()
    layout = make_layout(exact, warm.pieces_per_leg - 1)
    result = solve_nlp(
        exact,
        layout,
        WarmStart(warm.dt, warm.thrust, warm.knot_velocities),
        time_limit_s=attempts.remaining(),
    )
    attempts.iterations += result.iterations
    attempts.timings["nlp"] = attempts.timings.get("nlp", 0.0) + time.perf_counter() - t0
    if not result.success:
        return None
    trajectory, report = _finish_nlp(exact, layout, result, attempts, [])
    return trajectory if report.ok else None


def _sharpest_turn_deg(layout: LegLayout) -> float:
    """The largest heading change between consecutive legs (degrees; 0 on one straight line)."""
    legs = layout.leg_displacements
    if legs.shape[0] < 2:
        return 0.0
    unit = legs / np.linalg.norm(legs, axis=1, keepdims=True)
    cos_turn = np.clip(np.sum(unit[1:] * unit[:-1], axis=1), -1.0, 1.0)
    return float(np.degrees(np.arccos(np.min(cos_turn))))


def _refine(
    problem: PlanningProblem,
    layout: LegLayout,
    found: _Verified,
    attempts: _Attempts,
    notes: list[str],
) -> _Verified:
    """``found`` with every piece split in two and re-optimised, if that verifies faster."""
    if (
        layout.n_legs >= PROBING_MIN_LEGS
        or attempts.out_of_time()
        or _sharpest_turn_deg(layout) < REFINE_MIN_TURN_DEG
    ):
        return found
    trajectory = found[0]
    finer = make_layout(problem, 2 * layout.pieces_per_leg - 1)
    dt = np.repeat(trajectory.dt / 2.0, 2)
    thrust = np.repeat(trajectory.thrust, 2, axis=0)
    _, velocities = propagate(
        problem.drag_per_s, dt, problem.r0, problem.v0, thrust + problem.gravity
    )
    result = solve_nlp(
        problem,
        finer,
        WarmStart(dt, thrust, velocities),
        time_limit_s=attempts.remaining(),
        max_iterations=(
            REFINE_MAX_ITERATIONS_AIRFRAME if problem.has_airframe else REFINE_MAX_ITERATIONS
        ),
    )
    attempts.iterations += result.iterations
    if not result.success:
        notes.append(f"refinement K{finer.pieces_per_leg - 1}: IPOPT {result.return_status}")
        return found
    refined = _finish_nlp(problem, finer, result, attempts, notes)
    if not refined[1].ok or refined[0].duration >= trajectory.duration * (1.0 - 1e-6):
        return found
    notes.append(
        f"refined to K = {finer.pieces_per_leg - 1}: {refined[0].duration:.3f} s "
        f"instead of {trajectory.duration:.3f} s ({result.iterations} iterations)"
    )
    return refined


def _bangbang(
    problem: PlanningProblem, attempts: _Attempts, notes: list[str]
) -> tuple[str, _Verified, str, str]:
    from onboard.planning.baselines import bang_singular_bang_result
    from onboard.planning.reference import ReferenceSolveError, ShootingResult

    t0 = time.perf_counter()
    result: ShootingResult | None = None
    try:  # IPOPT failing on the box (a leg it cannot fly in time) left plan() as a traceback
        result = bang_singular_bang_result(problem, time_limit_s=attempts.remaining())
    except ReferenceSolveError as exc:
        attempts.failures.append(f"bangbang: {exc}")
        attempts.timed_out = exc.status == "Maximum_WallTime_Exceeded"
    attempts.timings["bangbang"] = time.perf_counter() - t0
    if result is not None:
        report = verify(problem, result.trajectory)
        if report.ok:
            why = "bang-singular-bang baseline (thrust box), as requested"
            return "bangbang", (result.trajectory, report), "optimal", why
        attempts.failures.append("bangbang: " + "; ".join(report.failures))
    name, trajectory, report = _fallback(problem, attempts, None, notes)
    status = "time_limit" if attempts.timed_out else "fallback"
    return name, (trajectory, report), status, "; ".join(attempts.failures)


def _attempt(
    problem: PlanningProblem,
    method: Method,
    attempts: _Attempts,
    notes: list[str],
    *,
    by_lanes: bool = True,
) -> tuple[str, _Verified, str, str]:
    """(method reached, verified trajectory, status, reason) for :func:`plan`."""
    if method == "bangbang":
        return _bangbang(problem, attempts, notes)
    if method == "nlp" and by_lanes:
        stitched = _by_lanes(problem, attempts, notes)
        if stitched is not None:
            return "nlp-lanes", stitched, "optimal", "mid-lane viewpoints at the periodic velocity"
    # 0. the NLP solver's build needs only the problem's shape: overlap it with the SOCP
    if method == "nlp":
        shape = make_layout(problem)
        threading.Thread(
            target=prepare_solver,
            args=(shape, solver_features(problem, shape)),
            name="nlp-build",
            daemon=True,
        ).start()
    socp, fallback = _warm_start(problem, attempts, notes, for_nlp=method == "nlp")
    socp_traj = fallback.get() if method == "socp" else None
    if socp_traj is not None:
        return "socp", socp_traj, "optimal", "fixed-step SOCP, as requested"
    if method == "nlp" and socp is not None:
        t0 = time.perf_counter()
        found = _nlp_chain(problem, socp, fallback, attempts, notes)
        attempts.timings["nlp"] = time.perf_counter() - t0
        if found is not None:
            reason = (
                "; ".join(attempts.failures)
                if attempts.failures
                else ("free-step NLP solved from the SOCP warm start")
            )
            return found[0], found[1], "optimal", reason
    name, trajectory, report = _fallback(problem, attempts, fallback, notes)
    reason = "; ".join(attempts.failures) or "no NLP attempted"
    if attempts.timed_out:
        return (
            name,
            (trajectory, report),
            "time_limit",
            f"time limit {attempts.time_limit_s} s reached; {reason}",
        )
    return name, (trajectory, report), "fallback", reason


def plan(
    problem: PlanningProblem,
    *,
    method: Method = "nlp",
    time_limit_s: float | None = None,
) -> Plan:
    """The fastest verified trajectory the chosen method finds within ``time_limit_s``."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    attempts = _Attempts.starting(time_limit_s)
    notes = list(problem.notes)
    return attempts.plan(problem, notes, _attempt(problem, method, attempts, notes))


def plan_paper(
    problem: PlanningProblem, switching_points: int, *, time_limit_s: float | None = None
) -> Plan:
    """The seed paper's method on this code: the yardstick ``bench/planner.py`` sets beside
    :func:`plan`, so that what our choices buy is measured, not assumed.

    ``switching_points`` (the paper's K) thrust switches per leg, the thrust on the sphere
    ``|u| = u_max`` (Pontryagin's boundary), one free-step NLP from the same SOCP warm start;
    none of the ball, the finer split or the refinement. Re-shot and verified like every plan:
    where the NLP fails or does not verify, the SOCP or stop-and-go stands in ("fallback").
    """
    paper = replace(problem, switching_points=check_switching_points(switching_points))
    attempts = _Attempts.starting(time_limit_s)
    notes = list(paper.notes)
    socp, fallback = _warm_start(paper, attempts, notes, for_nlp=True)
    found: _Verified | None = None
    if socp is not None:
        t0 = time.perf_counter()
        result = solve_nlp(
            paper,
            socp.layout,
            WarmStart(socp.dt, socp.thrust, socp.knot_velocities),
            thrust_set=ThrustBall.of(paper, sphere=True),
            time_limit_s=attempts.remaining(),
        )
        attempts.iterations += result.iterations
        if result.success:
            found = _finish_nlp(paper, socp.layout, result, attempts, notes)
            if not found[1].ok:
                attempts.failures.append("verification failed: " + "; ".join(found[1].failures))
                found = None
        else:
            attempts.failures.append(f"IPOPT {result.return_status}")
            attempts.timed_out = result.return_status == "Maximum_WallTime_Exceeded"
        attempts.timings["nlp"] = time.perf_counter() - t0
    reason = "; ".join(attempts.failures) or "the paper's sphere NLP from the SOCP warm start"
    if found is not None:
        return attempts.plan(paper, notes, (f"paper-K{switching_points}", found, "optimal", reason))
    name, trajectory, report = _fallback(paper, attempts, fallback, notes)
    status = "time_limit" if attempts.timed_out else "fallback"
    return attempts.plan(paper, notes, (name, (trajectory, report), status, reason))
