"""systemd's watchdog: WATCHDOG=1 only while the event loop turns and, while a survey
streams, the setpoint stream keeps its beat; a stalled stream lets systemd restart us."""

from __future__ import annotations

from typing import TYPE_CHECKING

from onboard.service.notify import SystemdNotifier

if TYPE_CHECKING:
    from onboard.mission.daemon import Daemon


async def watchdog(daemon: Daemon, notifier: SystemdNotifier) -> None:
    """Beat at a third of systemd's interval; a live stream must have sent something since
    the last beat, or the beat is withheld."""
    interval = notifier.watchdog_interval_s
    if interval is None:
        return
    clock = daemon.clock
    last_sent = -1
    while True:
        await clock.sleep(interval / 3.0)
        streamer = daemon.streamer
        healthy = True
        if streamer is not None and not streamer.stopped.is_set():
            healthy = streamer.sent > last_sent
            last_sent = streamer.sent
        else:
            last_sent = -1
        if healthy:
            notifier.watchdog()
        notifier.status(daemon.status_line())
