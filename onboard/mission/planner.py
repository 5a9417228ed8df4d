"""The mission's planner: the job (viewpoints -> PLAN.json) and the worker process it runs in.

The job is plain data in, plain data out (the PLAN.json contract), so it crosses the process
boundary by pickle without dragging numpy views, CasADi objects or solver state along.

The daemon's event loop streams setpoints at 50 Hz; a solve in the same process would stall
it through the GIL, and a solver that hangs or crashes must not take the daemon with it. A
fresh ``spawn`` process (safe beside Zenoh's and MAVSDK's threads, unlike ``fork``) is killed
outright when the limit passes. Everything numeric the flight needs, the optional smoothing
included, is computed there.
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing as mp
import os
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from onboard.planning.smoothing import PolynomialTrajectory

#: PLAN.json key under which the worker returns the smoothed trajectory (planner.smoothing)
SMOOTHED_KEY = "smoothed"
#: samples along the smoothed trajectory to find the thrust it needs
_SMOOTHING_SAMPLES = 2000


@dataclass(frozen=True)
class PlanningJob:
    waypoints_ned: list[list[float]]
    start_position_ned: list[float]
    u_max: float
    v_max: float
    v_max_up: float
    v_max_down: float
    v_blur: float | None
    switching_points: int
    min_thrust_up: float
    time_limit_s: float
    # the airframe (onboard/resources/vehicles.toml through onboard.vehicles.planner_airframe); the
    # defaults give the drag-free point mass
    drag_per_s: float = 0.0
    tilt_max_deg: float | None = None
    v_max_horizontal: float | None = None
    # PX4 + airframe parameters (PX4 names) of the flight predictor; None: plan only, with
    # no prediction. With them, viewpoints whose predicted passage is faster than
    # ``passage_speed_target`` x v_blur are re-planned slower, at most ``max_replans`` times.
    predictor_params: dict[str, float] | None = None
    passage_speed_target: float = 0.84
    max_replans: int = 6
    speed_cap: bool = True
    # planner.smoothing: the worker also fits the paper's 4th-order polynomials to the plan
    smoothing: bool = False


#: What a worker keeps of its time limit for the work after the last plan (the flight
#: prediction, the encoding, the smoothing, the pipe back): a share of the limit, at least
#: the seconds below. The rest, less the worker's start-up, is the planner's.
FINISH_RESERVE_FRACTION = 0.1
FINISH_RESERVE_MIN_S = 2.0
#: The least time a plan is given, however late it starts: the pipeline's time-limit
#: fallback (stop-and-go), which is always verified.
MIN_PLANNING_S = 0.1


def planning_budget(time_limit_s: float, deadline_s: float | None) -> float:
    """The planner's own time limit: ``time_limit_s``, or what is left before the worker's
    ``deadline_s`` (``time.monotonic()``) after the reserve, whichever is less."""
    if deadline_s is None:
        return time_limit_s
    reserve = max(FINISH_RESERVE_MIN_S, FINISH_RESERVE_FRACTION * time_limit_s)
    left = deadline_s - time.monotonic() - reserve
    return max(min(time_limit_s, left), MIN_PLANNING_S)


def run_planning_job(job: PlanningJob, deadline_s: float | None = None) -> dict[str, Any]:
    """Plan, verify and encode; raises only if no verified trajectory exists.

    ``deadline_s`` is when the caller stops waiting (``time.monotonic()``, one clock for
    every process on Linux): the worker's start-up and the solver imports came out of the
    same limit, so the planner gets what is left (:func:`planning_budget`), not all of it.
    """
    from onboard.planning.pipeline import plan
    from onboard.planning.planfile import plan_to_json
    from onboard.planning.problem import make_problem

    time_limit_s = planning_budget(job.time_limit_s, deadline_s)

    problem = make_problem(
        job.waypoints_ned,
        u_max=job.u_max,
        v_max=job.v_max,
        v_max_up=min(job.v_max_up, job.v_max),
        v_max_down=min(job.v_max_down, job.v_max),
        v_blur=job.v_blur,
        switching_points=job.switching_points,
        start_position=job.start_position_ned,
        min_thrust_up=job.min_thrust_up,
        drag_per_s=job.drag_per_s,
        tilt_max_deg=job.tilt_max_deg,
        v_max_horizontal=job.v_max_horizontal,
    )
    if job.predictor_params is None:
        return _with_smoothing(job, plan_to_json(plan(problem, time_limit_s=time_limit_s)))
    from onboard.prediction import plan_flyable

    flyable = plan_flyable(
        problem,
        params=job.predictor_params,
        target_fraction=job.passage_speed_target,
        max_replans=job.max_replans,
        time_limit_s=time_limit_s,
        speed_cap=job.speed_cap,
    )
    encoded = plan_to_json(flyable.plan)
    encoded["prediction"] = flyable.to_json(job.v_blur, job.passage_speed_target)
    return _with_smoothing(job, encoded)


def _with_smoothing(job: PlanningJob, encoded: dict[str, Any]) -> dict[str, Any]:
    if job.smoothing:
        encoded[SMOOTHED_KEY] = smoothed_plan(encoded)
    return encoded


def smoothed_plan(plan_json: dict[str, Any]) -> dict[str, Any]:
    """The paper's 4th-order smoothing of a PLAN.json's pieces, as plain data, with the
    thrust acceleration it needs (the pieces respect u_max; the polynomials may not)."""
    from onboard.planning.planfile import trajectory_from_plan_json
    from onboard.planning.smoothing import smooth

    pieces = trajectory_from_plan_json(plan_json)
    smoothed = smooth(pieces)
    samples = smoothed.sample(np.linspace(0.0, smoothed.duration, _SMOOTHING_SAMPLES))
    needed = np.linalg.norm(samples.acceleration - pieces.gravity, axis=1)
    return {
        "knot_times": smoothed.knot_times.tolist(),
        "coefficients": smoothed.coefficients.tolist(),
        "waypoint_times_s": smoothed.waypoint_times_s.tolist(),
        "drag_per_s": smoothed.drag_per_s,
        "thrust_needed": float(np.max(needed)),
    }


def smoothed_trajectory(smoothed: dict[str, Any]) -> PolynomialTrajectory:
    """The trajectory of :func:`smoothed_plan`'s data: arrays only, no math on the loop."""
    return PolynomialTrajectory(
        knot_times=np.asarray(smoothed["knot_times"], dtype=float),
        coefficients=np.asarray(smoothed["coefficients"], dtype=float),
        waypoint_times_s=np.asarray(smoothed["waypoint_times_s"], dtype=float),
        drag_per_s=float(smoothed["drag_per_s"]),
    )


class WorkerError(RuntimeError):
    """The job did not return a result; ``kind`` is "timeout", "crashed" or "raised"."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class _Raised:
    type_name: str
    message: str
    traceback: str


#: The child yields the CPU to the 50 Hz stream: lower priority, and one BLAS/OpenMP thread
#: (MUMPS under IPOPT would otherwise take both cores of a Jetson-class computer).
CHILD_NICE = 10
CHILD_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _child_niceness() -> int:
    """The child's niceness: :data:`CHILD_NICE` above this process's, at most 19."""
    return min(19, os.getpriority(os.PRIO_PROCESS, 0) + CHILD_NICE)


def _lower_priority(pid: int, niceness: int) -> None:
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, pid, niceness)


def _child(conn: Connection, fn: Callable[..., Any], args: tuple[Any, ...], niceness: int) -> None:
    _lower_priority(0, niceness)  # the parent did too, unless this ran first
    for name in CHILD_THREAD_ENV:  # before the job imports numpy / casadi
        os.environ[name] = "1"
    try:
        result: Any = fn(*args)
    except BaseException as error:  # report everything to the parent, then exit
        result = _Raised(type(error).__name__, str(error), traceback.format_exc())
    try:
        conn.send(result)
    finally:
        conn.close()


async def run_in_worker(fn: Callable[..., Any], *args: Any, time_limit_s: float) -> Any:
    """``fn(*args)`` in a spawned process; its result, or :class:`WorkerError`.

    ``fn`` and its arguments and result must be picklable (module-level function, plain
    data). Cancellation of the awaiting task kills the child.
    """
    context = mp.get_context("spawn")
    parent_conn, child_conn = context.Pipe(duplex=False)
    niceness = _child_niceness()
    process = context.Process(target=_child, args=(child_conn, fn, args, niceness), daemon=True)
    process.start()
    # at once, not only in _child: the spawned interpreter first imports this module and numpy
    # (~0.3 s of CPU) at the parent's priority; with plans arriving every second beside the
    # stream that starved it (bench/streamer.py: gaps of 80 ms during machine stalls)
    if process.pid is not None:
        _lower_priority(process.pid, niceness)
    child_conn.close()
    loop = asyncio.get_running_loop()
    ready = asyncio.Event()
    loop.add_reader(parent_conn.fileno(), ready.set)
    try:
        try:
            await asyncio.wait_for(ready.wait(), timeout=time_limit_s)
        except asyncio.TimeoutError:
            raise WorkerError(
                "timeout", f"planner exceeded its time limit of {time_limit_s:g} s"
            ) from None
        try:
            result = parent_conn.recv()
        except EOFError:
            await loop.run_in_executor(None, process.join, 2.0)
            raise WorkerError(
                "crashed", f"planner worker died (exit code {process.exitcode})"
            ) from None
        if isinstance(result, _Raised):
            raise WorkerError("raised", f"{result.type_name}: {result.message}")
        return result
    finally:
        loop.remove_reader(parent_conn.fileno())
        parent_conn.close()
        if process.is_alive():
            process.kill()
        await loop.run_in_executor(None, process.join, 5.0)


async def plan_in_worker(job: PlanningJob, time_limit_s: float) -> dict[str, Any]:
    """The daemon's planner: :func:`run_planning_job` in a worker process, which answers
    before it is killed (the job's planning is held to what the start-up leaves)."""
    deadline = time.monotonic() + time_limit_s
    result: dict[str, Any] = await run_in_worker(
        run_planning_job, job, deadline, time_limit_s=time_limit_s
    )
    return result
