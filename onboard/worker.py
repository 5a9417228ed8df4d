"""Run a CPU-heavy job (the planner) in a child process with a hard time limit.

The daemon's event loop streams setpoints at 50 Hz; a solve in the same process would stall
it through the GIL, and a solver that hangs or crashes must not take the daemon with it. A
fresh ``spawn`` process (safe beside Zenoh's and MAVSDK's threads, unlike ``fork``) is killed
outright when the limit passes.
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing as mp
import os
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any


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


def _child(conn: Connection, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
    with contextlib.suppress(OSError):
        os.nice(CHILD_NICE)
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
    process = context.Process(target=_child, args=(child_conn, fn, args), daemon=True)
    process.start()
    child_conn.close()
    loop = asyncio.get_running_loop()
    ready = asyncio.Event()
    loop.add_reader(parent_conn.fileno(), ready.set)
    try:
        try:
            await asyncio.wait_for(ready.wait(), timeout=time_limit_s)
        except asyncio.TimeoutError:
            raise WorkerError("timeout", f"planner exceeded its time limit of {time_limit_s:g} s") from None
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
