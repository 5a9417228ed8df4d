"""Handing records to the daemon's listeners (recorder, bus) from the vehicle room's loops.

A listener that raises must never stop the loop that feeds it (the streamer, the
triggers): what to do about a broken recorder is the mission's decision, not the loop's.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def notify(listener: Callable[[T], None] | None, item: T, log: logging.Logger, what: str) -> bool:
    """``listener(item)``; its exception logged on ``log`` as "``what`` failed". False if it
    raised."""
    if listener is None:
        return True
    try:
        listener(item)
    except Exception:
        log.exception("%s failed", what)
        return False
    return True
