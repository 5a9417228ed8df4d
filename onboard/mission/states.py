"""The mission's states and the edges between them, as data.

IDLE -> PLANNING -> READY -> PREFLIGHT -> ARMING -> TAKEOFF -> SURVEY -> FINISHING -> IDLE,
ABORTING from any state the vehicle may be off the ground in (hold, then the end action),
REJECTED with the reason for a request or plan that cannot fly. The README's diagram is this
table; :func:`check_transition` refuses every edge not in it, so a statement out of order is
an error the daemon answers with a commanded hold, not a silent jump.
"""

from __future__ import annotations

import asyncio
import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from onboard.comms.messages import PlanRecord, SurveyRequest
from onboard.mission.ports import Recorder
from onboard.planning.trajectory import SampledTrajectory
from onboard.tasking import SurveyTask


class MissionState(str, enum.Enum):
    IDLE = "IDLE"
    PLANNING = "PLANNING"
    READY = "READY"
    PREFLIGHT = "PREFLIGHT"
    ARMING = "ARMING"
    TAKEOFF = "TAKEOFF"
    SURVEY = "SURVEY"
    FINISHING = "FINISHING"
    ABORTING = "ABORTING"
    REJECTED = "REJECTED"


S = MissionState

#: States in which the vehicle may be off the ground: leaving them goes through ABORTING.
AIRBORNE = frozenset({S.TAKEOFF, S.SURVEY, S.FINISHING, S.ABORTING})

#: Every edge the mission may take. On the ground a mission ends straight in IDLE (aborted,
#: or its recording closed after a rejection); once arming has begun it ends through
#: ABORTING or FINISHING, so the vehicle is always given a commanded end.
ALLOWED: Mapping[MissionState, frozenset[MissionState]] = {
    S.IDLE: frozenset({S.PLANNING}),
    S.REJECTED: frozenset({S.IDLE, S.PLANNING}),
    S.PLANNING: frozenset({S.READY, S.REJECTED, S.IDLE}),
    S.READY: frozenset({S.PREFLIGHT, S.REJECTED, S.IDLE}),
    S.PREFLIGHT: frozenset({S.ARMING, S.REJECTED, S.IDLE}),
    S.ARMING: frozenset({S.TAKEOFF, S.ABORTING}),
    S.TAKEOFF: frozenset({S.SURVEY, S.ABORTING}),
    S.SURVEY: frozenset({S.FINISHING, S.ABORTING}),
    S.FINISHING: frozenset({S.IDLE, S.ABORTING}),
    S.ABORTING: frozenset({S.IDLE}),
}


class TransitionRefused(RuntimeError):
    """An edge the state table does not allow; names both ends and what is allowed."""

    def __init__(self, from_state: MissionState, to_state: MissionState) -> None:
        allowed = ", ".join(sorted(s.value for s in ALLOWED[from_state])) or "none"
        super().__init__(
            f"state transition {from_state.value} -> {to_state.value} refused "
            f"(from {from_state.value} only to {allowed})"
        )
        self.from_state = from_state
        self.to_state = to_state


def check_transition(from_state: MissionState, to_state: MissionState) -> bool:
    """True if the edge is a real change, False for staying put; raises
    :class:`TransitionRefused` for an edge not in :data:`ALLOWED`."""
    if from_state == to_state:
        return False
    if to_state not in ALLOWED[from_state]:
        raise TransitionRefused(from_state, to_state)
    return True


@dataclass
class Mission:
    """What one mission carries through its states."""

    mission_id: str
    request: SurveyRequest
    task: SurveyTask
    recorder: Recorder | None
    start_requested: asyncio.Event = field(default_factory=asyncio.Event)
    abort_requested: asyncio.Event = field(default_factory=asyncio.Event)
    abort_reason: str = ""
    plan_json: dict[str, Any] | None = None
    plan_record: PlanRecord | None = None
    flown: SampledTrajectory | None = None  # the trajectory streamed (pieces or smoothed)
    viewpoint: int = 0
    survey_started_monotonic: float | None = None
    end_action: str = "land"
