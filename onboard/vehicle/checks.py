"""Argument checks the vehicle room's constructors share (a bad setting is refused at
start, naming the argument, before anything flies)."""

from __future__ import annotations

import math


def require_positive(unit: str, **values: float) -> None:
    """Each of ``values`` must be a finite number > 0 (``unit`` for the message, e.g. "s")."""
    suffix = f" {unit}" if unit else ""
    for name, value in values.items():
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{name}: must be a finite number > 0{suffix}, got {value}")


def require_range(name: str, value: float | None, low: float, high: float, unit: str) -> None:
    """``value`` (``None``: not set) must lie in [low, high]."""
    if value is not None and not (math.isfinite(value) and low <= value <= high):
        raise ValueError(f"{name}: must be in [{low:g}, {high:g}] {unit}, got {value}")
