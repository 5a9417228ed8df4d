"""The planner's worker process: results come back, crashes and hangs do not spread."""

from __future__ import annotations

import os
import signal
import time

import pytest

from onboard.mission.planner import (
    MIN_PLANNING_S,
    WorkerError,
    planning_budget,
    run_in_worker,
)


def _square(x: int) -> int:
    return x * x


def _hang(seconds: float) -> None:
    time.sleep(seconds)


def _segfault() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def _raise() -> None:
    raise ValueError("waypoints_ned: needs at least 2 distinct waypoints")


async def test_result_comes_back() -> None:
    assert await run_in_worker(_square, 7, time_limit_s=30.0) == 49


async def test_time_limit_kills_the_worker() -> None:
    started = time.monotonic()
    with pytest.raises(WorkerError) as raised:
        await run_in_worker(_hang, 60.0, time_limit_s=3.0)
    assert raised.value.kind == "timeout"
    assert "time limit of 3 s" in str(raised.value)
    assert time.monotonic() - started < 15.0


async def test_crash_is_reported_not_propagated() -> None:
    with pytest.raises(WorkerError) as raised:
        await run_in_worker(_segfault, time_limit_s=30.0)
    assert raised.value.kind == "crashed"
    assert "exit code -9" in str(raised.value)


async def test_exception_is_reported_with_its_message() -> None:
    with pytest.raises(WorkerError) as raised:
        await run_in_worker(_raise, time_limit_s=30.0)
    assert raised.value.kind == "raised"
    assert "ValueError: waypoints_ned: needs at least 2 distinct waypoints" in str(raised.value)


def _priority_and_threads() -> tuple[int, str | None]:
    return os.nice(0), os.environ.get("OPENBLAS_NUM_THREADS")


async def test_worker_yields_the_cpu_to_the_stream() -> None:
    parent_nice = os.nice(0)
    nice, blas_threads = await run_in_worker(_priority_and_threads, time_limit_s=30.0)
    assert nice >= min(19, parent_nice + 10)
    assert blas_threads == "1"


def test_the_planner_gets_what_the_workers_start_up_leaves() -> None:
    """The worker is killed at the limit, and its start-up (a spawned interpreter, numpy,
    CasADi: 5 s on a loaded machine) came out of it: a job that planned for the whole limit
    was killed before it could answer (a 216-viewpoint thermal survey, rejected)."""
    assert planning_budget(60.0, None) == 60.0  # in-process callers keep the whole limit
    now = time.monotonic()
    assert planning_budget(60.0, now + 60.0) <= 54.0  # a tenth kept for what follows
    assert planning_budget(60.0, now + 10.0) <= 8.0  # at least 2 s kept
    assert planning_budget(10.0, now + 100.0) == 10.0  # never more than the job's own
    assert planning_budget(60.0, now - 1.0) == MIN_PLANNING_S  # late: the fallback
