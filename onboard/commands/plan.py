"""``onboard plan PROBLEM.json --out PLAN.json``: the planner as a command-line tool.

Bad input exits with code 2 and one line on stderr naming the field; a plan that cannot be
verified is never written.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import stat
import sys
from pathlib import Path

from onboard.commands._files import plot_path_problem, read_input
from onboard.planning.pipeline import METHODS, Plan, PlanningFailed, plan
from onboard.planning.planfile import plan_to_json, problem_from_json
from onboard.planning.problem import ProblemError
from onboard.planning.trajectory import SampledTrajectory

PROBLEM_HELP = """\
PROBLEM.json fields (SI units, PX4 local NED: north, east, down):
  waypoints_ned       [[n, e, d], ...], flown in order (required, at most 20000)
  u_max               specific thrust bound, N/kg (required, > |g|, <= 1000)
  v_max               north and east speed bound, m/s (required); also vertical by default
  v_max_up            climb-rate bound (-v_d), m/s; null or absent: v_max
                      (PX4 MPC_Z_VEL_MAX_UP, 3 m/s by default)
  v_max_down          descent-rate bound (+v_d), m/s; null or absent: v_max
                      (PX4 MPC_Z_VEL_MAX_DN, 1.5 m/s by default)
  v_blur              speed bound at every viewpoint, m/s (>= 0.001; above 10000 it
                      cannot bind and is taken as 10000), or a list of one per waypoint;
                      null: none
  drag_per_s          linear drag per unit mass k in v' = u + g - k v, 1/s (default 0;
                      PX4 SIH: SIH_KDV / SIH_MASS = 1.0)
  tilt_max_deg        thrust tilt limit |u_xy| <= tan(tilt) (-u_z), degrees in (0, 90);
                      null or absent: none (PX4 MPC_TILTMAX_AIR, 45 by default)
  v_max_horizontal    bound on the horizontal speed |(v_n, v_e)|, m/s; null or absent: none
                      (PX4 MPC_XY_VEL_MAX, 12 by default)
  v_max_horizontal_legs
                      one |(v_n, v_e)| bound per leg, m/s (entry i: the leg into waypoint i,
                      entry 0 from the start; null: none of its own); absent: none
  v_max_vertical_legs likewise |v_d| per leg, m/s (0: a level leg)
  switching_points    constant-thrust pieces per leg minus one (default 3)
  start               {"position_ned", "velocity_ned"} (default: at rest on waypoint 0)
  end_velocity_ned    (default [0, 0, 0])
  min_thrust_up       keep -u_z >= this, N/kg (default 0)
  gravity_ned         [0, 0, g], down (default [0, 0, 9.81])
Every speed limit (v_max, v_max_up, v_max_down, v_max_horizontal, a leg's own bound) is
in [0.001, 1000] m/s; a field given twice is refused.
PLAN.json echoes the problem it solved under "problem", and the drag its pieces integrate
under "drag_per_s"."""


PLOT_SAMPLES = 20_000


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = PROBLEM_HELP
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument(
        "problem", type=Path, help="PROBLEM.json (waypoints and limits; fields below)"
    )
    parser.add_argument("--out", type=Path, required=True, help="where to write PLAN.json")
    parser.add_argument("--plot", type=Path, default=None, help="also draw the plan (PNG)")
    parser.add_argument(
        "--method",
        choices=METHODS,
        default="nlp",
        help="nlp (default), socp (warm start only) or bangbang (baseline)",
    )
    parser.add_argument(
        "--time-limit",
        type=float,
        default=None,
        metavar="SECONDS",
        help="wall-clock limit, checked between the planner's steps; the best verified "
        "fallback is returned",
    )
    parser.add_argument(
        "--smooth",
        action="store_true",
        help="also fit the paper's 4th-order polynomials and report their thrust",
    )


def _fail(message: str) -> int:
    print(f"onboard plan: error: {message}", file=sys.stderr)
    return 2


def _out_path_problem(path: Path) -> str | None:
    """An existing ``--out`` that is not a regular file (a device, a FIFO, a socket) is
    refused: the atomic replace would put a regular file in its place."""
    if path.exists() and not path.is_file():
        kind = "a directory" if path.is_dir() else "not a regular file"
        return f"--out: cannot write {path}: it is {kind}"
    return None


def _write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` all at once: a reader never sees half a PLAN.json. A
    symlink is written through; the file keeps its mode, a new one gets the umask's."""
    path = path.resolve() if path.is_symlink() else path
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
        if path.exists():
            os.chmod(tmp, stat.S_IMODE(path.stat().st_mode))
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _plot(result: Plan, path: Path, smoothed: SampledTrajectory | None) -> None:
    """Path (north-east), speed and thrust against time, waypoint instants marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    traj = result.trajectory
    # 50 per second, but a PNG shows no more than PLOT_SAMPLES: a 10 km leg at 1 cm/s (1e6 s)
    # asked for 5e7 samples, a MemoryError traceback
    times = np.linspace(0.0, traj.duration, min(max(200, int(traj.duration * 50)), PLOT_SAMPLES))
    s = traj.sample(times)
    fig, (ax_path, ax_speed, ax_thrust) = plt.subplots(3, 1, figsize=(8, 11))
    ax_path.plot(s.position[:, 1], s.position[:, 0], lw=1.2, label=result.method)
    wp = result.problem.waypoints
    ax_path.plot(wp[:, 1], wp[:, 0], "o", ms=3, label="viewpoints")
    if smoothed is not None:
        ss = smoothed.sample(times)
        ax_path.plot(ss.position[:, 1], ss.position[:, 0], "--", lw=1.0, label="smoothed")
    ax_path.set_xlabel("east (m)")
    ax_path.set_ylabel("north (m)")
    ax_path.set_aspect("equal", adjustable="datalim")
    ax_path.legend(loc="best")
    ax_path.set_title(f"{result.method}: {traj.duration:.2f} s ({result.status})")
    speed = np.linalg.norm(s.velocity, axis=1)
    ax_speed.plot(times, speed, label="|v|")
    for axis, name in enumerate("NED"):
        ax_speed.plot(times, s.velocity[:, axis], lw=0.8, label=f"v_{name}")
    ax_speed.axhline(result.problem.v_max, color="k", ls=":", lw=0.8)
    if result.problem.v_max_up is not None:  # climbing is v_d < 0
        ax_speed.axhline(-result.problem.v_up, color="g", ls=":", lw=0.8, label="-v_max_up")
    if result.problem.v_max_down is not None:
        ax_speed.axhline(result.problem.v_down, color="m", ls=":", lw=0.8, label="v_max_down")
    blur = result.problem.waypoint_v_blur
    if blur is not None:
        ax_speed.plot(traj.waypoint_times, blur, "r_", ms=8, label="v_blur")
    ax_speed.plot(traj.waypoint_times, np.linalg.norm(traj.waypoint_velocities, axis=1), "k.")
    ax_speed.set_ylabel("m/s")
    ax_speed.legend(loc="best", fontsize=7)
    thrust = np.linalg.norm(s.acceleration - result.problem.gravity, axis=1)
    ax_thrust.plot(times[:-1], thrust[:-1], label="|u|")
    ax_thrust.axhline(result.problem.u_max, color="k", ls=":", lw=0.8, label="u_max")
    ax_thrust.set_ylim(0.0, 1.1 * max(result.problem.u_max, float(np.max(thrust[:-1]))))
    ax_thrust.set_xlabel("time (s)")
    ax_thrust.set_ylabel("N/kg")
    ax_thrust.legend(loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    if args.time_limit is not None and not args.time_limit > 0.0:
        return _fail("--time-limit: must be > 0 seconds")
    for problem_with_path in (
        _out_path_problem(args.out),
        None if args.plot is None else plot_path_problem(args.plot),
    ):
        if problem_with_path is not None:
            return _fail(problem_with_path)
    try:
        raw = read_input(args.problem)
    except OSError as exc:
        return _fail(f"problem: cannot read {args.problem}: {exc.strerror}")
    try:
        problem = problem_from_json(raw)
    except ProblemError as exc:
        return _fail(str(exc))
    try:
        result = plan(problem, method=args.method, time_limit_s=args.time_limit)
    except PlanningFailed as exc:
        print(f"onboard plan: {exc}", file=sys.stderr)  # it says "no verified trajectory"
        return 1
    except ImportError as exc:  # the bang-singular-bang baseline lives in another module
        return _fail(f"--method: {args.method} unavailable ({exc})")
    document = plan_to_json(result)
    smoothed = None
    smoothing_report = None
    if args.smooth:
        from onboard.planning.smoothing import smooth_and_verify

        smoothed, report = smooth_and_verify(problem, result.trajectory)
        smoothing_report = report
        document["smoothing"] = {
            "verification": report.to_json(),
            "thrust_needed_ratio": report.max_thrust_ratio,
        }
    if args.plot is not None:  # first: a plot that cannot be written leaves no PLAN.json
        try:
            _plot(result, args.plot, smoothed)
        except OSError as exc:
            return _fail(f"--plot: cannot write {args.plot}: {exc.strerror}")
        except ValueError as exc:  # what matplotlib says of a format it cannot write
            return _fail(f"--plot: cannot write {args.plot}: {exc}")
    try:
        _write_atomic(args.out, json.dumps(document, indent=1, allow_nan=False) + "\n")
    except OSError as exc:  # a read-only or missing place, a directory: nothing is written
        return _fail(f"--out: cannot write {args.out}: {exc.strerror}")
    print(
        f"{result.method} ({result.status}): {result.duration_s:.3f} s through "
        f"{problem.n_waypoints} waypoints, computed in {result.timings_s['total']:.3f} s; "
        f"verified: {'yes' if result.verification.ok else 'NO'}"
    )
    for note in problem.notes:
        print(f"note: {note}")
    if smoothing_report is not None:
        verdict = "within" if smoothing_report.ok else "NOT within"
        print(
            f"smoothed: {verdict} the limits, thrust {smoothing_report.max_thrust_ratio:.2f} x "
            "u_max (the pieces, not the polynomials, are the plan)"
        )
    return 0
