"""Supervised tasks: one crash cancels its siblings and surfaces."""

from __future__ import annotations

import asyncio

import pytest

from onboard.mission.supervise import supervise


async def test_a_crash_cancels_the_siblings_and_propagates() -> None:
    cancelled = asyncio.Event()

    async def forever() -> None:
        try:
            await asyncio.sleep(3600)
        except asyncio.CancelledError:
            cancelled.set()
            raise

    async def crash() -> None:
        await asyncio.sleep(0.01)
        raise RuntimeError("telemetry pump died")

    with pytest.raises(RuntimeError, match="telemetry pump died"):
        await supervise(forever(), crash())
    assert cancelled.is_set()


async def test_all_finishing_returns_and_outer_cancel_reaches_children() -> None:
    results: list[int] = []

    async def put(x: int) -> None:
        await asyncio.sleep(0.01 * x)
        results.append(x)

    await supervise(put(2), put(1))
    assert sorted(results) == [1, 2]

    started, stopped = asyncio.Event(), asyncio.Event()

    async def long() -> None:
        started.set()
        try:
            await asyncio.sleep(3600)
        finally:
            stopped.set()

    task = asyncio.ensure_future(supervise(long()))
    await asyncio.wait_for(started.wait(), 5.0)  # cancelled once running, not before
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert stopped.is_set()
