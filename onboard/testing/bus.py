"""``CollectingBus``: the mission's ``Bus`` seam without Zenoh, keeping what would go to
the ground station (statuses, events, telemetry) for a test or a script to read."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field

from onboard.comms.messages import Event, Status, Telemetry
from onboard.mission.ports import CommandHandler, SurveyHandler


@dataclass
class CollectingBus:
    statuses: list[Status] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    telemetry: list[Telemetry] = field(default_factory=list)
    started: bool = False
    closed: bool = False

    def start(
        self, loop: asyncio.AbstractEventLoop, on_survey: SurveyHandler, on_command: CommandHandler
    ) -> None:
        self.started = True

    def publish_status(self, status: Status) -> None:
        self.statuses.append(status)

    def publish_telemetry(self, telemetry: Telemetry) -> None:
        self.telemetry.append(telemetry)

    def publish_event(self, event: Event) -> None:
        self.events.append(event)

    def close(self) -> None:
        self.closed = True
