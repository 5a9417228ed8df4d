"""Zenoh key expressions: every key of a drone lives under ``onboard/<vehicle_id>/``.

Defined once so the daemon, the CLI, the README and the access-control rules agree.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

PREFIX = "onboard"
_VEHICLE_ID = re.compile(r"[A-Za-z0-9_\-]{1,64}")


def check_vehicle_id(vehicle_id: str) -> str:
    """A vehicle id is one key segment: no ``/``, no wildcards, nothing to escape."""
    if _VEHICLE_ID.fullmatch(vehicle_id) is None:
        raise ValueError(f"vehicle_id {vehicle_id!r} must be 1-64 letters, digits, '_' or '-'")
    return vehicle_id


@dataclass(frozen=True)
class Keys:
    """The keys of one vehicle; ``Keys("drone1").survey == "onboard/drone1/survey"``.

    ``survey`` and ``command`` are the daemon's queryables, ``status``, ``telemetry`` and
    ``events`` its publishers, ``alive`` its liveliness token; each is ``root/<its name>``.
    """

    vehicle_id: str
    root: str = field(init=False)
    survey: str = field(init=False)
    command: str = field(init=False)
    status: str = field(init=False)
    telemetry: str = field(init=False)
    events: str = field(init=False)
    alive: str = field(init=False)

    def __post_init__(self) -> None:
        root = f"{PREFIX}/{check_vehicle_id(self.vehicle_id)}"
        object.__setattr__(self, "root", root)  # frozen: the keys follow from the id alone
        for leaf in ("survey", "command", "status", "telemetry", "events", "alive"):
            object.__setattr__(self, leaf, f"{root}/{leaf}")


ALL_ALIVE = f"{PREFIX}/*/alive"
"""Liveliness query / subscription matching every drone's token."""


def vehicle_from_key(key: str) -> str | None:
    """``onboard/drone1/alive`` -> ``drone1``; None for a key outside the prefix."""
    parts = str(key).split("/")
    if len(parts) >= 2 and parts[0] == PREFIX and _VEHICLE_ID.fullmatch(parts[1]):
        return parts[1]
    return None
