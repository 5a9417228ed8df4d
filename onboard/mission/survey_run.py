"""The SURVEY state: the 50 Hz stream, the camera triggers and the watch, under one
supervisor, and the verdict on how the stream stopped.

The watch aborts on a tracking error above ``vehicle.max_tracking_error_m`` or a battery
below ``battery.abort_percent``; leaving OFFBOARD (a pilot, or PX4's own failsafe) is never
fought; every other stop ends in HOLD (if the streamer's own was not acknowledged) and the
end action.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

from onboard.comms.messages import CameraFeedback
from onboard.mission.records import setpoint_record, trigger_record
from onboard.mission.states import Mission, MissionState
from onboard.mission.supervise import supervise
from onboard.planning.trajectory import SampledTrajectory
from onboard.vehicle.camera import (
    CameraTrigger,
    PlannedViewpoint,
    TriggerEvent,
    TriggerFeedback,
    make_backend,
)
from onboard.vehicle.protocol import VehicleError
from onboard.vehicle.streamer import (
    SetpointStreamer,
    StopReason,
    StopRules,
    StreamedSetpoint,
    StreamResult,
)

if TYPE_CHECKING:
    from onboard.mission.daemon import Daemon

log = logging.getLogger("onboard.daemon")

WATCH_PERIOD_S = 0.1
#: how long the streamer waits for PX4 to acknowledge its HOLD, in command timeouts
HOLD_TIMEOUT_COMMANDS = 6


class SurveyRun:
    def __init__(
        self,
        daemon: Daemon,
        mission: Mission,
        trajectory: SampledTrajectory,
        viewpoints: Sequence[PlannedViewpoint],
    ) -> None:
        self.d = daemon
        self.mission = mission
        self.trajectory = trajectory
        self.viewpoints = list(viewpoints)
        camera = daemon.config.camera
        self.trigger = CameraTrigger(
            daemon.vehicle,
            make_backend(camera.backend, daemon.vehicle, camera.component_id),
            rules=camera,
            clock=daemon.clock,
            on_trigger=self._on_trigger,
            on_feedback=self._on_camera_feedback,
            utc=daemon.clock.wall,
        )

    async def camera_preflight(self) -> str | None:
        """The camera backend's own verdict (TRIG_MODE...), None when it is ready."""
        try:
            await asyncio.wait_for(
                self.trigger.preflight(), timeout=self.d.config.vehicle.command_timeout_s
            )
        except (VehicleError, asyncio.TimeoutError) as error:
            return f"camera: {error or 'no answer'}"
        return None

    def _streamer(self) -> SetpointStreamer:
        vehicle = self.d.config.vehicle
        return SetpointStreamer(
            self.d.vehicle,
            clock=self.d.clock,
            rate_hz=vehicle.setpoint_rate_hz,
            preroll_s=vehicle.offboard_preroll_s,
            rules=StopRules(telemetry_timeout_s=vehicle.telemetry_timeout_s),
            hold_timeout_s=vehicle.command_timeout_s * HOLD_TIMEOUT_COMMANDS,
            on_setpoint=self._on_setpoint,
            on_stop=self._on_stream_stop,
            utc=self.d.clock.wall,
        )

    async def fly(self) -> None:
        mission, d = self.mission, self.d
        streamer = self._streamer()
        d.streamer = streamer
        d.transition(MissionState.SURVEY, f"{mission.task.grid.n_viewpoints} viewpoints")
        mission.survey_started_monotonic = d.clock.monotonic() + d.config.vehicle.offboard_preroll_s
        outcome: list[StreamResult] = []

        async def stream() -> None:
            yaw = mission.task.grid.camera_yaw_deg
            outcome.append(await streamer.run(self.trajectory, yaw_deg=yaw))

        try:
            await supervise(stream(), self._triggers(streamer), self.watch(streamer))
        finally:
            d.streamer = None
        await self._judge(outcome[0])

    async def _triggers(self, streamer: SetpointStreamer) -> None:
        """The pictures; a camera that fails is said, and the survey flies on without it
        (the vehicle's safety does not depend on its pictures)."""
        try:
            await self.trigger.run(streamer, self.viewpoints)
        except Exception as error:
            log.exception("camera triggers failed")
            self.d.event("error", f"camera triggers failed: {error}; the survey flies on")

    async def watch(self, streamer: SetpointStreamer) -> None:
        """Abort on a tracking error or battery the mission cannot afford."""
        try:
            await self._watch(streamer)
        except Exception as error:  # a watch that cannot watch is no reason to fly on
            log.exception("survey watch failed")
            self.d.abort(f"survey watch failed: {error}")

    async def _watch(self, streamer: SetpointStreamer) -> None:
        clock, vehicle, config = self.d.clock, self.d.vehicle, self.d.config
        limit = config.vehicle.max_tracking_error_m
        while True:
            await clock.sleep(WATCH_PERIOD_S)
            if streamer.stopped.is_set():
                # Stopped streams are judged by their stop reason: the trajectory clock runs
                # on while telemetry is stale (link lost), which is no tracking error.
                return
            if streamer.stalled():
                # The daemon itself was frozen: the streamer stops on the stall when it next
                # wakes. A tracking error measured now is only the stall's echo (the plan ran
                # on, the vehicle did not), and would name the wrong cause.
                continue
            snap = vehicle.telemetry
            # The plan where it was when the position was measured: a position that is late
            # (a link dropping, its silence not yet ruled on) is no tracking error.
            measured = snap.position_time_s if math.isfinite(snap.position_time_s) else None
            t = streamer.trajectory_time(measured)
            if t is not None and math.isfinite(snap.position_ned[0]):
                at = min(max(t, 0.0), self.trajectory.duration)
                error = math.dist(snap.position_ned, self.trajectory.sample(at).position)
                if error > limit:
                    self.d.abort(
                        f"tracking error {error:.1f} m above "
                        f"vehicle.max_tracking_error_m = {limit:g} m"
                    )
                    return
            battery = snap.battery_percent
            if math.isfinite(battery) and battery < config.battery.abort_percent:
                self.d.abort(f"battery {battery:.0f} % below battery.abort_percent")
                return

    async def _judge(self, outcome: StreamResult) -> None:
        mission, d, trigger = self.mission, self.d, self.trigger
        fired = sum(1 for e in trigger.events if e.accepted is not False)
        missed = sum(1 for e in trigger.events if e.missed)
        stats = outcome.stats
        d.event(
            "info",
            f"survey stream stopped: {outcome.reason.value} ({outcome.detail}); "
            f"{fired}/{mission.task.grid.n_viewpoints} triggers, {missed} missed; "
            f"measured lag {trigger.measured_lag_s:.2f} s; setpoint period p99 "
            f"{stats.p99_s * 1e3:.1f} ms, max {stats.max_s * 1e3:.1f} ms, "
            f"{stats.missed_deadlines} deadlines skipped",
            reason=outcome.reason.value,
        )
        if outcome.reason == StopReason.COMPLETED:
            d.transition(MissionState.FINISHING, f"survey flown; end action {mission.end_action}")
            await d.flight.end_action(mission, hold_first=False)
            return
        if outcome.reason == StopReason.MODE_LEFT_OFFBOARD:
            # A pilot (or PX4's own failsafe) has the vehicle: never fight it.
            d.fail(f"survey stopped: {outcome.detail}")
            d.transition(MissionState.ABORTING, f"{outcome.detail}; vehicle left to the pilot")
            return
        # The streamer's own stop (telemetry silent, a send error) is the cause; an abort
        # requested while it was already stopping (the watch, a command) is not.
        reason = f"survey stopped: {outcome.detail}"
        if outcome.reason == StopReason.ABORTED and mission.abort_reason:
            reason = mission.abort_reason
        d.fail(reason)
        d.transition(MissionState.ABORTING, reason)
        await d.flight.end_action(mission, hold_first=not outcome.hold.acked)

    # ---- what the survey records as it flies ------------------------------------------------

    def _on_stream_stop(self, reason: StopReason, detail: str) -> None:
        # At the moment it stops, before the HOLD (which can take seconds on a lost link):
        # the ground station hears of it at once, and the recording has when.
        self.d.event(
            "warning" if reason != StopReason.COMPLETED else "info",
            f"setpoint stream stopped: {reason.value} ({detail})",
            reason=reason.value,
        )

    def _on_setpoint(self, record: StreamedSetpoint) -> None:
        self.d.record(setpoint_record(record))

    def _on_trigger(self, event: TriggerEvent) -> None:
        mission = self.mission
        mission.viewpoint = max(mission.viewpoint, event.index + 1)
        self.d.record(trigger_record(event, mission.task.grid.viewpoints[event.index]))
        n = mission.task.grid.n_viewpoints
        if event.missed:
            self.d.event(
                "warning",
                f"viewpoint {event.index + 1}/{n} missed: {event.reason}",
                viewpoint=event.index,
            )
        else:
            speed = event.speed if math.isfinite(event.speed) else None
            self.d.event(
                "trigger",
                f"viewpoint {event.index + 1}/{n} ({event.fired_by})",
                viewpoint=event.index,
                speed=speed,
            )
        self.d.publish_status()

    def _on_camera_feedback(self, feedback: TriggerFeedback) -> None:
        self.d.record(
            CameraFeedback(
                time=self.d.clock.wall(),
                seq=feedback.seq,
                time_usec=feedback.time_usec,
                viewpoint=feedback.index,
            )
        )
