"""Supervised long-lived tasks (trio's nursery; ``asyncio.TaskGroup`` needs 3.11 and the
Jetson runs 3.10): the first task to fail cancels the others and its error propagates, so a
crash lands in the abort path instead of leaving a half-alive daemon."""

from __future__ import annotations

import asyncio
from collections.abc import Coroutine
from typing import Any


async def supervise(*coroutines: Coroutine[Any, Any, Any]) -> None:
    """Run until all finish, or until one raises (then cancel the rest and re-raise)."""
    tasks = [asyncio.ensure_future(coroutine) for coroutine in coroutines]
    try:
        done, _pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_EXCEPTION)
        for task in done:
            if not task.cancelled() and task.exception() is not None:
                raise task.exception()  # type: ignore[misc]
        await asyncio.gather(*tasks)
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
