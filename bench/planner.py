"""Planner benchmark: survey time against the limit and the baselines, and compute time.

One line per case, then compute time against N on one lawnmower family. Prints figures
and never asserts a target: a missed target prints ``target ... MISSED``. Exits non-zero
only if a trajectory (ours, the limit or a baseline) fails the verifier.

    .venv/bin/python bench/planner.py            # everything (a few minutes on 2 cores)
    .venv/bin/python bench/planner.py --quick    # skip the 800- and 1000-viewpoint cases
    .venv/bin/python bench/planner.py --only daemon-800,zigzag-150   # just these cases

Cases ``sih-*`` fly PX4 SIH's airframe (linear drag 1 /s, 45 deg tilt cone, 12 m/s horizontal
speed norm, 3 / 1.5 m/s climb / descent, u_max 16 N/kg); the limit solver, the baselines and
the verifier use the same model. Columns: ``ours`` the planner's survey time; ``limit`` the 16-pieces-per-leg reference
(:mod:`onboard.planning.reference`): up to 100 viewpoints the best verified one of independent
starts (ours, stop-and-go, bang-singular-bang; ``limit_from`` says which won), beyond that
refined from ours; ``ratio`` = ours / limit; ``bsb``
bang-singular-bang and ``conv_amax`` / ``conv_3`` the conventional survey at
``sqrt(u_max^2 - g^2)`` and at PX4's MPC_ACC_HOR = 3 m/s^2, each with ours / it in
parentheses; socp/nlp/total the planner's compute time (wall; ``cpu`` the process CPU
time of the same plan, all threads: on a shared machine the steadier figure) (``nlp`` includes waiting for the CasADi build that
overlaps the SOCP: a cold solver is charged, as a cold daemon would be); ``limit_s`` the
reference's; ``dive`` how far the plan sinks below its lowest viewpoint and ``vz`` its
extreme vertical speeds (NED, climb negative).

Under each case, one row per method, measured in the same run: ours, the seed paper's method
on our code at K = 1 and K = 3 switching points (``paper-K1``/``paper-K3``: the sphere
``|u| = u_max``, one NLP, no refinement; ``reached`` says when it fell back to the SOCP),
bang-singular-bang and the two conventional surveys, each against the limit and against ours.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from onboard.planning.baselines import (
    PX4_MPC_ACC_HOR_DEFAULT,
    bang_singular_bang,
    conventional_survey,
)
from onboard.planning.pipeline import Plan, plan, plan_paper
from onboard.planning.problem import FloatArray, PlanningProblem, make_problem
from onboard.planning.reference import best_limit, limit_result
from onboard.planning.trajectory import PiecewiseThrustTrajectory
from onboard.planning.verify import verify
from onboard.survey.camera import Camera
from onboard.survey.coverage import area_polygon, survey_grid

# The targets of the issue "The planner: the last percent and the last second"; a row
# that misses one prints MISSED.
RATIO_TARGET = 1.002
# Up to this many viewpoints the limit is the best of independent starts (the planner's plan,
# stop-and-go, bang-singular-bang: reference.best_limit); beyond, refined from ours only.
INDEPENDENT_STARTS_MAX_N = 100
BSB_TARGET = 0.95
# The seed paper's switching-point settings, run on our code beside ours (plan_paper); a
# setting whose sphere NLP wanders is cut off and falls back, as a flight's would.
PAPER_SWITCHING_POINTS = (1, 3)
PAPER_TIME_LIMIT_S = 30.0
SMALL_N, SMALL_COMPUTE_S = 50, 0.1
LARGE_N, LARGE_COMPUTE_S = 800, 1.1

# The paper's camera: 87 x 71 deg field of view (a 4:3 image; the vertical extent of a 4:3
# sensor with an 87 deg width is 70.9 deg, which the camera model takes as its height).
PAPER_CAMERA = Camera.from_fov(
    "paper 87x71", hfov_deg=87.0, vfov_deg=71.0, image_width_px=4000, image_height_px=3000
)


@dataclass(frozen=True)
class Case:
    name: str
    problem: PlanningProblem
    lanes: tuple[tuple[int, int], ...] | None
    note: str
    large: bool = False


def lawnmower(
    n_lanes: int,
    points_per_lane: int,
    lane_spacing_m: float,
    point_spacing_m: float,
    altitude_m: float,
) -> tuple[FloatArray, tuple[tuple[int, int], ...]]:
    """Boustrophedon viewpoints, lanes along east, stepping north; and the lane index ranges."""
    points: list[list[float]] = []
    lanes: list[tuple[int, int]] = []
    for lane in range(n_lanes):
        east = [point_spacing_m * j for j in range(points_per_lane)]
        if lane % 2:
            east.reverse()
        first = len(points)
        points += [[lane_spacing_m * lane, e, -altitude_m] for e in east]
        lanes.append((first, len(points) - 1))
    return np.asarray(points), tuple(lanes)


def _lanes_from_index(lane_index: np.ndarray) -> tuple[tuple[int, int], ...]:
    lanes: list[tuple[int, int]] = []
    start = 0
    for i in range(1, len(lane_index) + 1):
        if i == len(lane_index) or lane_index[i] != lane_index[start]:
            if i - 1 > start:
                lanes.append((start, i - 1))
            start = i
    return tuple(lanes)


def _survey_case(
    name: str,
    width_m: float,
    height_m: float,
    altitude_m: float,
    front: float,
    side: float,
    *,
    u_max: float,
    v_max: float,
    v_blur: float,
    note: str,
    large: bool = False,
    v_max_up: float | None = None,
    v_max_down: float | None = None,
    airframe: dict[str, float] | None = None,
) -> Case:
    area = area_polygon([(0.0, 0.0), (height_m, 0.0), (height_m, width_m), (0.0, width_m)])
    grid = survey_grid(
        area, PAPER_CAMERA, altitude_m=altitude_m, overlap_front=front, overlap_side=side
    )
    problem = make_problem(
        grid.viewpoints,
        u_max=u_max,
        v_max=v_max,
        v_blur=v_blur,
        v_max_up=v_max_up,
        v_max_down=v_max_down,
        **(airframe or {}),
    )
    return Case(name, problem, _lanes_from_index(np.asarray(grid.lane_index)), note, large)


# PX4 SIH's airframe (onboard/resources/vehicles.toml px4-sih-quadx): drag SIH_KDV / SIH_MASS = 1 /s,
# MPC_TILTMAX_AIR 45 deg, MPC_XY_VEL_MAX 12 m/s, MPC_Z_VEL_MAX_UP/DN 3/1.5 m/s, and the
# planner's u_max = planner.thrust_fraction 0.8 x 4 SIH_T_MAX / SIH_MASS = 16 N/kg.
# 1 km x 1 km at 80 m, 80 % front / 70 % side overlap: _survey_case's area and overlaps
KM2_80M = (1000.0, 1000.0, 80.0, 0.8, 0.7)
SIH = {"drag_per_s": 1.0, "tilt_max_deg": 45.0, "v_max_horizontal": 12.0}
SIH_LIMITS = {"u_max": 16.0, "v_max": 12.0, "v_max_up": 3.0, "v_max_down": 1.5}


def cases() -> list[Case]:
    # The paper's grid: lanes at x = 0, 10, 20, 30 with points at y = 0, 10, 20.
    grid_points, grid_lanes = lawnmower(4, 3, 10.0, 10.0, 10.0)
    return [
        *_drag_free_cases(grid_points, grid_lanes),
        *_zigzag_cases(),
        *_daemon_cases(),
        *_airframe_cases(grid_points, grid_lanes),
    ]


def random_viewpoints(n_points: int, seed: int) -> FloatArray:
    """Viewpoints scattered in a 100 m x 100 m box, 10-40 m up (an inspection, not a lawnmower):
    every leg turns and climbs or descends."""
    points: FloatArray = np.random.default_rng(seed).uniform(
        [-50.0, -50.0, -40.0], [50.0, 50.0, -10.0], (n_points, 3)
    )
    return points


def zigzag(n_points: int, leg_m: float, turn_deg: float, altitude_m: float = 30.0) -> FloatArray:
    """Viewpoints on a level zigzag: every leg ``leg_m`` long, the heading turning by
    ``turn_deg`` alternately left and right (legs at +-turn/2 about north)."""
    half = math.radians(turn_deg) / 2.0
    points = [np.array([0.0, 0.0, -altitude_m])]
    for i in range(n_points - 1):
        heading = half if i % 2 == 0 else -half
        points.append(points[-1] + leg_m * np.array([math.cos(heading), math.sin(heading), 0.0]))
    return np.asarray(points)


def _zigzag_cases() -> list[Case]:
    """Sharp reversals at a low v_blur: where K + 1 pieces per leg find the wrong basin
    (issue 12: 0.87 % above an independent optimum at +-150 deg)."""
    return [
        Case(
            f"zigzag-{turn}",
            make_problem(zigzag(10, 20.0, float(turn)), u_max=14.0, v_max=10.0, v_blur=2.0),
            None,
            f"10 viewpoints, 20 m legs, +-{turn} deg turns, v_blur 2",
        )
        for turn in (90, 150, 170)
    ]


def daemon_job_points() -> FloatArray:
    """bench/streamer.py's 800-viewpoint PlanningJob: 20 lanes along east, 30 m apart,
    viewpoints every 25 m, at 60 m (the first lane at 20 m north of the start)."""
    points, _ = lawnmower(20, 40, 30.0, 25.0, 60.0)
    shifted: FloatArray = points + np.array([20.0, 0.0, 0.0])
    return shifted


def _daemon_cases() -> list[Case]:
    """What the daemon really plans: PX4's vertical bounds (MPC_Z_VEL_MAX_UP 3 / _DN 1.5)."""
    _, lanes = lawnmower(20, 40, 30.0, 25.0, 60.0)
    return [
        Case(
            "daemon-800",
            make_problem(
                daemon_job_points(),
                u_max=14.0,
                v_max=10.0,
                v_max_up=3.0,
                v_max_down=1.5,
                v_blur=5.0,
                start_position=[0.0, 0.0, -60.0],
            ),
            lanes,
            "bench/streamer.py's PlanningJob, vz 3/1.5",
            large=True,
        ),
        _survey_case(
            "km2-80m-noblur",
            *KM2_80M,
            u_max=14.0,
            v_max=10.0,
            v_blur=None,
            v_max_up=3.0,
            v_max_down=1.5,
            note="km2-80m without a blur bound, vz 3/1.5",
            large=True,
        ),
    ]


def _airframe_cases(grid_points: FloatArray, grid_lanes: tuple[tuple[int, int], ...]) -> list[Case]:
    """The same surveys flown by PX4 SIH's airframe (drag, tilt cone, xy speed norm)."""
    return [
        Case(
            "sih-paper-grid",
            make_problem(grid_points, v_blur=None, **SIH_LIMITS, **SIH),
            grid_lanes,
            "paper grid, SIH airframe",
        ),
        _survey_case(
            "sih-paper-flight",
            40.0,
            30.0,
            10.0,
            0.5,
            0.5,
            v_blur=8.0,
            note="paper flight, SIH airframe",
            airframe=SIH,
            **SIH_LIMITS,
        ),
        _survey_case(
            "sih-paper-area-50",
            350.0,
            600.0,
            120.0,
            0.5,
            0.5,
            v_blur=5.0,
            note="paper-area-50, SIH airframe",
            airframe=SIH,
            **SIH_LIMITS,
        ),
        Case(
            "sih-3d-20",
            make_problem(
                random_viewpoints(20, seed=7),
                v_blur=np.random.default_rng(7).uniform(1.0, 5.0, 20).tolist(),
                **SIH_LIMITS,
                **SIH,
            ),
            None,
            "20 random 3-D viewpoints, v_blur 1-5 each, SIH airframe",
        ),
        _survey_case(
            "sih-km2-80m",
            *KM2_80M,
            v_blur=5.0,
            note="km2-80m, SIH airframe",
            airframe=SIH,
            large=True,
            **SIH_LIMITS,
        ),
    ]


def _drag_free_cases(
    grid_points: FloatArray, grid_lanes: tuple[tuple[int, int], ...]
) -> list[Case]:
    return [
        Case(
            "paper-grid",
            make_problem(grid_points, u_max=12.0, v_max=10.0),
            grid_lanes,
            "paper: NLP 16.3 s, bang-bang 17.5 s",
        ),
        _survey_case(
            "paper-flight",
            40.0,
            30.0,
            10.0,
            0.5,
            0.5,
            u_max=10.5,
            v_max=12.0,
            v_blur=8.0,
            note="paper flew it in 23 s",
        ),
        _survey_case(
            "paper-area-50",
            350.0,
            600.0,
            120.0,
            0.5,
            0.5,
            u_max=14.0,
            v_max=10.0,
            v_blur=5.0,
            note="350 m x 600 m at 120 m, 50 % overlap",
        ),
        _survey_case(
            "paper-area-50-vz",
            350.0,
            600.0,
            120.0,
            0.5,
            0.5,
            u_max=14.0,
            v_max=10.0,
            v_blur=5.0,
            v_max_up=3.0,
            v_max_down=1.5,
            note="as paper-area-50 with PX4's MPC_Z_VEL_MAX_UP 3 / _DN 1.5 m/s",
        ),
        _survey_case(
            "paper-area-75",
            350.0,
            600.0,
            120.0,
            0.75,
            0.75,
            u_max=14.0,
            v_max=10.0,
            v_blur=5.0,
            note="350 m x 600 m at 120 m, 75 % overlap",
        ),
        _survey_case(
            "km2-80m",
            *KM2_80M,
            u_max=14.0,
            v_max=10.0,
            v_blur=5.0,
            note="1 km x 1 km at 80 m, 80/70 %, paper's u/v limits",
            large=True,
        ),
    ]


def _timed(fn: Callable[[], Plan], repeat: int) -> tuple[Plan, float]:
    """Best of ``repeat`` runs: the machine is shared, the fastest run is the planner's cost.

    Also returns the least CPU time (s) of the runs, all threads of this process (the
    solver build overlaps the SOCP): on a loaded machine wall time measures the neighbours.
    """
    best: Plan | None = None
    cpu = math.inf
    for _ in range(repeat):
        started = time.process_time()
        result = fn()
        cpu = min(cpu, time.process_time() - started)
        if best is None or result.timings_s["total"] < best.timings_s["total"]:
            best = result
    assert best is not None
    return best, cpu


def _check(
    label: str, problem: PlanningProblem, trajectory: PiecewiseThrustTrajectory, failures: list[str]
) -> None:
    report = verify(problem, trajectory)
    if not report.ok:
        failures.append(f"{label}: " + "; ".join(report.failures))


def run_case(case: Case, misses: list[str]) -> bool:
    problem = case.problem
    n = problem.n_waypoints
    ours, cpu_s = _timed(lambda: plan(problem, method="nlp"), 3 if n <= 100 else 1)
    failures: list[str] = []
    _check("ours", problem, ours.trajectory, failures)
    t0 = time.perf_counter()
    if n <= INDEPENDENT_STARTS_MAX_N:
        limit_from, limit = best_limit(problem, ours.trajectory)
    else:
        limit_from, limit = "planner", limit_result(problem, ours.trajectory)
    limit_s = time.perf_counter() - t0
    _check("limit", problem, limit.trajectory, failures)
    bsb = bang_singular_bang(problem)
    _check("bsb", problem, bsb, failures)
    conv_amax = conventional_survey(problem, lanes=case.lanes)
    conv_3 = conventional_survey(problem, PX4_MPC_ACC_HOR_DEFAULT, lanes=case.lanes)
    _check("conv_amax", problem, conv_amax.trajectory, failures)
    _check("conv_3", problem, conv_3.trajectory, failures)

    t_ours = ours.duration_s
    t_limit = limit.trajectory.duration
    ratio = t_ours / t_limit
    timings = ours.timings_s
    verified = "ok" if not failures else "FAIL(" + " | ".join(failures) + ")"
    print(
        f"case={case.name} N={n} ours={t_ours:.2f}s limit={t_limit:.2f}s ratio={ratio:.4f} "
        f"dive={_dive_m(problem, ours.trajectory):.2f}m "
        f"vz=[{-ours.verification.max_climb_speed:.2f},{ours.verification.max_descent_speed:.2f}] "
        f"bsb={bsb.duration:.2f}s ({t_ours / bsb.duration:.3f}) "
        f"conv_amax={conv_amax.duration:.1f}s ({t_ours / conv_amax.duration:.3f}) "
        f"conv_3={conv_3.duration:.1f}s ({t_ours / conv_3.duration:.3f}) "
        f"socp={timings.get('socp', 0.0):.3f}s nlp={timings.get('nlp', 0.0):.3f}s "
        f"total={timings['total']:.3f}s cpu={cpu_s:.3f}s ipopt_it={ours.ipopt_iterations} "
        f"method={ours.method} limit_s={limit_s:.1f} limit_it={limit.iterations} "
        f"limit_from={limit_from} "
        + (
            f"tilt={ours.verification.max_tilt_deg:.1f}deg "
            f"vxy={ours.verification.max_horizontal_speed:.2f} "
            if problem.drag_per_s > 0.0 or problem.tilt_max_deg is not None
            else ""
        )
        + f"verified={verified}  [{case.note}]",
        flush=True,
    )
    _method_rows(
        case,
        ours,
        t_limit,
        (("bsb", bsb), ("conv_amax", conv_amax.trajectory), ("conv_3", conv_3.trajectory)),
        failures,
    )
    if ratio > RATIO_TARGET:
        misses.append(f"target ours/limit <= {RATIO_TARGET} on {case.name}: {ratio:.4f} MISSED")
    if case.name == "paper-grid" and t_ours > BSB_TARGET * bsb.duration:
        misses.append(
            f"target ours <= {BSB_TARGET} x bsb on paper-grid: {t_ours / bsb.duration:.3f} MISSED"
        )
    _compute_target(case.name, n, timings["total"], misses)
    return not failures


def _method_rows(
    case: Case,
    ours: Plan,
    t_limit: float,
    baselines: tuple[tuple[str, PiecewiseThrustTrajectory], ...],
    failures: list[str],
) -> None:
    """One row per method, side by side in this run: ours, the seed paper's method on our code
    at K = 1 and K = 3 (:func:`plan_paper`: the sphere, no refinement), and the baselines.
    ``reached`` is what produced the row's trajectory (a paper setting whose NLP fails falls
    back to the SOCP like every plan); ``vs_ours`` > 1 is slower than ours."""
    rows: list[tuple[str, float, str]] = [("ours", ours.duration_s, _plan_columns(ours))]
    for k in PAPER_SWITCHING_POINTS:
        paper = plan_paper(case.problem, k, time_limit_s=PAPER_TIME_LIMIT_S)
        _check(f"paper-K{k}", paper.problem, paper.trajectory, failures)
        rows.append((f"paper-K{k}", paper.duration_s, _plan_columns(paper)))
    rows += [(name, trajectory.duration, "") for name, trajectory in baselines]
    for name, duration, columns in rows:
        print(
            f"  case={case.name} method={name:<10} time={duration:.2f}s "
            f"vs_limit={duration / t_limit:.4f} vs_ours={duration / ours.duration_s:.4f}" + columns,
            flush=True,
        )


def _plan_columns(result: Plan) -> str:
    return (
        f" compute={result.timings_s['total']:.3f}s ipopt_it={result.ipopt_iterations} "
        f"reached={result.method} status={result.status}"
    )


def _dive_m(problem: PlanningProblem, trajectory: PiecewiseThrustTrajectory) -> float:
    """How far the plan sinks below its lowest viewpoint (m): what ``v_max_down`` limits."""
    times = np.linspace(0.0, trajectory.duration, max(2, int(trajectory.duration / 0.05)))
    lowest = float(np.max(problem.waypoints[:, 2]))  # NED: down is +
    return max(0.0, float(np.max(trajectory.sample(times).position[:, 2])) - lowest)


def _compute_target(label: str, n: int, total_s: float, misses: list[str]) -> None:
    if n <= SMALL_N and total_s > SMALL_COMPUTE_S:
        misses.append(
            f"target compute <= {SMALL_COMPUTE_S} s for N <= {SMALL_N} on {label}: "
            f"{total_s:.3f} s MISSED"
        )
    if SMALL_N < n <= LARGE_N and total_s > LARGE_COMPUTE_S:
        misses.append(
            f"target compute <= {LARGE_COMPUTE_S} s for N <= {LARGE_N} on {label}: "
            f"{total_s:.3f} s MISSED"
        )


def scaling(sizes: list[int], misses: list[str]) -> bool:
    """Compute time against N: lanes of 10 viewpoints 20 m apart, lanes 40 m apart, 80 m up."""
    print("scaling: lawnmower, 10 viewpoints per lane, 20 m x 40 m, u_max 14, v_max 10, v_blur 5")
    print(
        f"{'N':>6} {'ours_s':>10} {'socp_s':>8} {'nlp_s':>8} {'total_s':>8} {'cpu_s':>8} "
        f"{'ipopt_it':>8} "
        f"{'method':>12} verified"
    )
    ok = True
    points_n: list[tuple[int, float]] = []
    for n in sizes:
        points, _ = lawnmower(max(1, n // 10), 10, 40.0, 20.0, 80.0)
        points = points[:n]
        problem = make_problem(points, u_max=14.0, v_max=10.0, v_blur=5.0)
        result, cpu_s = _timed(
            lambda problem=problem: plan(problem, method="nlp"), 3 if n <= 100 else 1
        )
        report = verify(problem, result.trajectory)
        ok = ok and report.ok
        t = result.timings_s
        print(
            f"{n:>6} {result.duration_s:>10.2f} {t.get('socp', 0.0):>8.3f} "
            f"{t.get('nlp', 0.0):>8.3f} {t['total']:>8.3f} {cpu_s:>8.3f} "
            f"{result.ipopt_iterations:>8} "
            f"{result.method:>12} {'ok' if report.ok else 'FAIL: ' + '; '.join(report.failures)}",
            flush=True,
        )
        points_n.append((n, t["total"]))
        _compute_target(f"scaling N={n}", n, t["total"], misses)
    if len(points_n) >= 2:
        (n0, t0), (n1, t1) = points_n[-2], points_n[-1]
        slope = math.log(t1 / t0) / math.log(n1 / n0)
        first, last = points_n[0], points_n[-1]
        overall = math.log(last[1] / first[1]) / math.log(last[0] / first[0])
        print(
            f"growth: compute ~ N^{overall:.2f} over N={first[0]}..{last[0]}, "
            f"N^{slope:.2f} over the last step (1.00 = linear)"
        )
    return ok


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick",
        action="store_true",
        help="skip the 800-viewpoint case and N = 1000 in the scaling table",
    )
    parser.add_argument(
        "--only",
        default="",
        help="comma-separated case names: run only these (and no scaling table)",
    )
    args = parser.parse_args(argv)
    only = {name for name in args.only.split(",") if name}
    # Warm up imports and CasADi/IPOPT plugin loading so the first case is not charged.
    warm_points, _ = lawnmower(1, 3, 10.0, 10.0, 10.0)
    plan(make_problem(warm_points, u_max=12.0, v_max=10.0))
    misses: list[str] = []
    ok = True
    for case in cases():
        if (args.quick and case.large) or (only and case.name not in only):
            continue
        ok = run_case(case, misses) and ok
    sizes = [10, 30, 100, 300] if args.quick else [10, 30, 100, 300, 1000]
    if not only:
        ok = scaling(sizes, misses) and ok
    for miss in misses:
        print(miss)
    if not misses:
        print("all targets met")
    if not ok:
        print("VERIFICATION FAILED", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
