"""The camera trigger's settings, validated once.

They are the ``[camera]`` section's trigger keys as well: the config's section derives
from this struct, so the names, defaults and ranges are written here only and the
daemon hands its section to the trigger as it is.
"""

from __future__ import annotations

from typing import ClassVar

import msgspec

from onboard.vehicle.checks import require_range

#: A viewpoint planned slower than this is a stop: fired at the closest approach, not at a
#: plane crossing (the camera, and the flight prediction reading its pictures).
STOP_SPEED_M_S = 0.5
#: A stop passed within this many ``miss_tolerance_m`` while moving away is fired at once
#: (the closest approach is behind it); further off, the vehicle may still come back to it.
#: The flight prediction (``onboard.prediction``) reads a stop's picture by the same rule.
PASSED_STOP_FACTOR = 2.0


class TriggerRules(msgspec.Struct, frozen=True, kw_only=True):
    latency_s: float = 0.05
    """Command to exposure."""
    link_latency_s: float = 0.01
    """A telemetry sample's age on arrival."""
    tracking_lag_s: float = 0.25
    """Setpoint to vehicle, until this flight's crossings have measured it."""
    crossing_window_s: float = 1.5
    """How far either side of its expected time a viewpoint's crossing counts."""
    miss_tolerance_m: float = 0.5
    """How far past the plane a picture may still be taken."""

    #: each setting's range and unit: a value outside is refused, naming the setting
    RANGES: ClassVar[dict[str, tuple[float, float, str]]] = {
        "latency_s": (0.0, 2.0, "s"),
        "link_latency_s": (0.0, 0.5, "s"),
        "tracking_lag_s": (0.0, 2.0, "s"),
        "crossing_window_s": (0.2, 10.0, "s"),
        "miss_tolerance_m": (0.01, 10.0, "m"),
    }

    def __post_init__(self) -> None:
        for name, (low, high, unit) in self.RANGES.items():
            require_range(name, getattr(self, name), low, high, unit)
