"""One MAVSDK call, bounded and with every failure named: the rule the link's parts share.

A timed-out call keeps running in MAVSDK's executor thread (it cannot be interrupted);
MAVSDK's own command timeouts end it.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import TypeVar

from mavsdk.asyncio import MavsdkError

from onboard.vehicle.protocol import CommandRefused, CommandTimeout, NotConnected, VehicleError

T = TypeVar("T")

#: MAVSDK results that mean "no answer", not "the autopilot said no".
TIMEOUT_RESULTS = frozenset({"TIMEOUT", "CONNECTION_ERROR", "NO_SYSTEM"})

Refusal = Callable[[str, str], VehicleError]


def result_name(error: BaseException) -> str:
    """MAVSDK's result name of a failed call (``COMMAND_DENIED``...), else its text."""
    result = getattr(error, "result", None)
    return getattr(result, "name", None) or str(error) or type(error).__name__


def need(plugin: T | None) -> T:
    """``plugin``, or NotConnected when the link has not connected yet."""
    if plugin is None:
        raise NotConnected("not connected: call connect() first")
    return plugin


def refused_or_timeout(
    what: str, error: BaseException, timeout_s: float, refused: Refusal | None, detail: str = ""
) -> VehicleError:
    """The VehicleError for a MAVSDK failure: a timeout when nobody answered, else the
    refusal (``refused`` builds a specific one, e.g. ArmRefused)."""
    result = result_name(error)
    if result in TIMEOUT_RESULTS:
        return CommandTimeout(f"{what} ({result})", timeout_s)
    if refused is not None:
        return refused(result, detail)
    return CommandRefused(what, result, detail)


async def bounded_call(
    what: str,
    call: Callable[[], Awaitable[T]],
    timeout_s: float,
    refused: Refusal | None = None,
    detail: Callable[[], str] = lambda: "",
    errors: tuple[type[BaseException], ...] = (MavsdkError,),
) -> T:
    """``call()`` within ``timeout_s``; every failure a named VehicleError. ``detail``
    says why in the autopilot's words (its recent STATUSTEXT)."""
    try:
        return await asyncio.wait_for(call(), timeout=timeout_s)
    except asyncio.TimeoutError:
        raise CommandTimeout(what, timeout_s) from None
    except errors as error:
        text = "" if result_name(error) in TIMEOUT_RESULTS else detail()
        raise refused_or_timeout(what, error, timeout_s, refused, text) from None
