"""Supervised tasks (trio's nursery; ``asyncio.TaskGroup`` needs 3.11 and the Jetson runs
3.10): children live only inside the call that started them, the first to fail cancels the
others and its error propagates, and a cancelled child is always awaited, so a crash lands
in the abort path instead of leaving a half-alive daemon or a task nobody waits for."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Coroutine, Iterable
from typing import Any, TypeVar

log = logging.getLogger(__name__)
T = TypeVar("T")


async def supervise(*coroutines: Coroutine[Any, Any, Any]) -> None:
    """Run until all finish, or until one raises (then cancel the rest and re-raise)."""
    loop = asyncio.get_running_loop()
    tasks = [loop.create_task(coroutine) for coroutine in coroutines]
    try:
        done, _pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_EXCEPTION)
        for task in done:
            error = None if task.cancelled() else task.exception()
            if error is not None:
                raise error
        await asyncio.gather(*tasks)
    finally:
        await cancel_and_wait(tasks)


async def cancel_and_wait(tasks: Iterable[asyncio.Task[Any]]) -> None:
    """Cancel ``tasks`` and wait until each has finished its own cleanup. A cancellation of
    the caller while it waits propagates (and the children have been cancelled already)."""
    pending = [task for task in tasks if not task.done()]
    for task in pending:
        task.cancel()
    if pending:
        await asyncio.wait(pending)


async def unless_set(stop: asyncio.Event, work: Coroutine[Any, Any, T]) -> asyncio.Task[T] | None:
    """``work``'s finished task (its ``result()`` gives the value or raises its error), or
    None if ``stop`` was set first; ``work`` is then cancelled and awaited (a planner worker
    is killed, a take-off wait given up)."""
    loop = asyncio.get_running_loop()
    task = loop.create_task(work)
    stopped = loop.create_task(stop.wait())
    try:
        await asyncio.wait({task, stopped}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        given_up = not task.done()
        await cancel_and_wait((task, stopped))
    if not given_up:
        return task
    if not task.cancelled() and task.exception() is not None:
        # It failed while being given up: the stop is the cause, its error only a report.
        log.warning("given up after the stop, and it failed: %r", task.exception())
    return None
