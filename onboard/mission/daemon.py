"""The mission daemon: the ground link's handlers, the mission's lifecycle, status and events.

It owns no math and no protocol: the survey room makes viewpoints, the planner runs in a
worker process, the flight sequence is ``flight.py``, and the vehicle, the ground link and
the recorder are seams (``ports.py``) so this file is tested against scripted fakes and
flown through MAVSDK, Zenoh and MCAP unchanged. Every failure path ends in a commanded hold
or the end action and is recorded; the daemon itself never exits on a bad request or a
failed mission.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Mapping
from typing import Literal

import msgspec

from onboard.comms.messages import (
    Command,
    CommandReply,
    ErrorCode,
    Event,
    StateTransition,
    Status,
    SurveyReply,
    SurveyRequest,
    new_mission_id,
)
from onboard.config import Config
from onboard.mission.clock import SystemClock
from onboard.mission.flight import FlightSequence
from onboard.mission.planner import plan_in_worker
from onboard.mission.ports import (
    Bus,
    Clock,
    LiveSink,
    PlannerRunner,
    Recorder,
    RecorderFactory,
)
from onboard.mission.records import (
    mission_status,
    recording_metadata,
    topic_of,
    viewpoints_record,
)
from onboard.mission.request import RequestError, decode_request, task_for_request
from onboard.mission.states import Mission, MissionState, TransitionRefused, check_transition
from onboard.mission.telemetry import TelemetryPumps
from onboard.record import foxglove
from onboard.survey.camera import Camera
from onboard.survey.errors import GeofenceError, SurveyError
from onboard.tasking import SurveyTask
from onboard.vehicle.protocol import Vector3, Vehicle
from onboard.vehicle.streamer import SetpointStreamer

log = logging.getLogger("onboard.daemon")

SHUTDOWN_GRACE_S = 30.0
EventKind = Literal["transition", "trigger", "info", "warning", "error"]
EventData = str | float | int | bool | None
_LOG_LEVEL = {"warning": logging.WARNING, "error": logging.ERROR}


class Daemon:
    def __init__(
        self,
        config: Config,
        *,
        vehicle: Vehicle,
        bus: Bus,
        recorder_factory: RecorderFactory | None,
        cameras: Mapping[str, Camera],
        planner: PlannerRunner = plan_in_worker,
        clock: Clock | None = None,
        live: LiveSink | None = None,
    ) -> None:
        self.config = config
        self.live = live  # the Foxglove live view: every recorded message, as it is recorded
        self.vehicle = vehicle
        self.bus = bus
        self.recorder_factory = recorder_factory
        self.cameras = cameras
        self.planner = planner
        self.clock: Clock = clock if clock is not None else SystemClock()
        self.state = MissionState.IDLE
        self.mission: Mission | None = None
        self.last_error: str | None = None
        self.last_recording: str | None = None
        self.transitions: list[StateTransition] = []
        self._streamer: SetpointStreamer | None = None
        self._mission_task: asyncio.Task[None] | None = None
        self.flight = FlightSequence(self)
        self.telemetry = TelemetryPumps(vehicle, bus, self.clock, self.record)

    # ---- status, events, the recording -----------------------------------------------------

    @property
    def streamer(self) -> SetpointStreamer | None:
        """The survey's setpoint streamer while one runs (the watchdog listens to its beat)."""
        return self._streamer

    @streamer.setter
    def streamer(self, streamer: SetpointStreamer | None) -> None:
        self._streamer = streamer

    def home_lla(self) -> Vector3 | None:
        """The origin of PX4's local frame (its home), once the autopilot has reported it."""
        return self.vehicle.home_lla

    def status(self, message: str | None = None) -> Status:
        recording = self.last_recording
        mission = self.mission
        if mission and mission.recorder and mission.recorder.path:
            recording = str(mission.recorder.path)
        return mission_status(
            self.config.vehicle_id,
            self.state.value,
            mission,
            self.clock.monotonic(),
            last_error=self.last_error,
            recording=recording,
            message=message,
            time=self.clock.wall(),
        )

    def status_line(self) -> str:
        """The one-line status for systemd: state, and the mission's viewpoint count."""
        mission = self.mission
        if mission is None:
            return self.state.value
        return (
            f"{self.state.value} {mission.mission_id} "
            f"{mission.viewpoint}/{mission.task.grid.n_viewpoints}"
        )

    def publish_status(self, message: str | None = None) -> None:
        status = self.status(message)
        self.bus.publish_status(status)
        self.record(status)

    def event(self, kind: EventKind, message: str, **data: EventData) -> None:
        mission_id = self.mission.mission_id if self.mission else None
        record = Event(
            time=self.clock.wall(),
            kind=kind,
            message=message,
            mission_id=mission_id,
            data=data or None,
        )
        self.bus.publish_event(record)
        self.record(record)
        level = kind if kind in ("warning", "error") else "info"
        log.log(_LOG_LEVEL.get(level, logging.INFO), "%s", message)
        self.record(foxglove.log(self.clock.wall_ns(), level, message, name="onboard.daemon"))

    def fail(self, reason: str) -> None:
        """Note the mission's last error (status and the final report carry it)."""
        self.last_error = reason

    def record(self, message: msgspec.Struct) -> None:
        """Into the live view and the mission's recording, on the channel of its type."""
        topic = topic_of(message)
        if self.live is not None:
            self._tee_live(self.live, topic, message)
        mission = self.mission
        if mission is None or mission.recorder is None:
            return
        try:
            mission.recorder.write(topic, message)
        except Exception as error:  # a recording failure is reported, never fatal by itself
            self._recording_failed(error)

    def _tee_live(self, live: LiveSink, topic: str, message: msgspec.Struct) -> None:
        """The live view sees what the recording sees, mission or not; a failing view is
        switched off and said so once, and never touches the mission."""
        try:
            live.write(topic, message)
        except Exception as error:
            self.live = None
            log.exception("live view failed; switched off")
            self.event("error", f"live view failed and is switched off: {error}")

    def _recording_failed(self, error: BaseException) -> None:
        mission = self.mission
        if mission is None or mission.recorder is None:
            return
        message = f"recording failed: {error}"
        self.last_error = message
        self.event("error", message)
        if mission.recorder.path is not None:  # what reached the disk is still worth reading
            self.last_recording = str(mission.recorder.path)
        mission.recorder = None
        if self.config.record.on_error == "abort":
            self.abort(message)

    def transition(self, to: MissionState, reason: str) -> None:
        """Take an edge of the state table; a refused edge is said, aborts the mission and
        raises :class:`TransitionRefused`, which the mission task ends in a commanded hold."""
        try:
            if not check_transition(self.state, to):
                return
        except TransitionRefused as refused:
            self.event("error", f"{refused}; ending the mission safely")
            self.abort(str(refused))
            raise
        record = StateTransition(
            time=self.clock.wall(),
            from_state=self.state.value,
            to_state=to.value,
            reason=reason,
            mission_id=self.mission.mission_id if self.mission else None,
        )
        self.transitions.append(record)
        self.state = to
        self.record(record)
        self.event(
            "transition",
            f"{record.from_state} -> {record.to_state}: {reason}",
            from_state=record.from_state,
            to_state=record.to_state,
        )
        self.publish_status(reason)

    def reject(self, reason: str) -> None:
        self.last_error = reason
        self.transition(MissionState.REJECTED, reason)

    # ---- the ground link's handlers ----------------------------------------------------------

    async def on_survey(self, payload: bytes) -> SurveyReply:
        """Answer at once; planning and flight follow on ``status``."""
        if self.state not in (MissionState.IDLE, MissionState.REJECTED):
            return SurveyReply.refused(
                "busy",
                f"mission {self.mission.mission_id if self.mission else '?'} is "
                f"{self.state.value}; abort it or wait for IDLE",
            )
        decoded = self._decode(payload)
        if isinstance(decoded, SurveyReply):
            return decoded
        request, task = decoded
        mission_id = new_mission_id(self.clock.wall())
        self.start_mission(mission_id, request, task, payload)
        return SurveyReply.ok(mission_id)

    def _decode(self, payload: bytes) -> tuple[SurveyRequest, SurveyTask] | SurveyReply:
        """The request and what it resolves to, or the refusal naming the field."""
        try:
            request = decode_request(payload, self.config.zenoh.max_request_bytes)
            return request, task_for_request(request, self.config, self.cameras, self.home_lla())
        except RequestError as error:
            self.event("warning", f"survey request refused: {error}")
            return SurveyReply.refused(error.code, error.message, error.field)
        except SurveyError as error:
            code: ErrorCode = "geofence" if isinstance(error, GeofenceError) else "invalid"
            self.event("warning", f"survey request refused: {error}")
            return SurveyReply.refused(code, error.message, error.field)

    async def on_command(self, command: Command) -> CommandReply:
        return answer_command(self, command)

    # ---- the mission's lifecycle -------------------------------------------------------------

    def start_mission(
        self, mission_id: str, request: SurveyRequest, task: SurveyTask, raw: bytes
    ) -> None:
        self.mission = Mission(
            mission_id=mission_id,
            request=request,
            task=task,
            recorder=self._start_recording(mission_id, raw),
            end_action=request.end_action or self.config.mission.end_action,
        )
        self.last_error = None
        self.record(request)
        self.record(self.viewpoints_record(self.mission))
        self.transition(MissionState.PLANNING, f"survey {mission_id} accepted")
        self._mission_task = asyncio.get_running_loop().create_task(
            self._run_mission(self.mission), name=f"mission-{mission_id}"
        )

    def _start_recording(self, mission_id: str, raw: bytes) -> Recorder | None:
        """The mission's recorder; a recorder that cannot start is said, and the mission
        flies unrecorded (the daemon must not refuse a survey for a full disk)."""
        if self.recorder_factory is None:
            return None
        try:
            return self.recorder_factory(
                mission_id, recording_metadata(self.config, mission_id, raw)
            )
        except Exception as error:
            self.last_error = f"recording could not start: {error}"
            self.event("error", self.last_error)
            return None

    def viewpoints_record(self, mission: Mission) -> msgspec.Struct:
        home = mission.task.home if mission.task.home is not None else self.home_lla()
        return viewpoints_record(mission.mission_id, mission.task, home)

    def abort(self, reason: str) -> None:
        mission = self.mission
        if mission is None or mission.abort_requested.is_set():
            return
        mission.abort_reason = reason
        mission.abort_requested.set()
        if self._streamer is not None:
            self._streamer.abort(reason)

    async def _run_mission(self, mission: Mission) -> None:
        try:
            await self.flight.fly(mission)
        except asyncio.CancelledError:
            # Shutdown (SIGTERM) mid-mission: bring the vehicle to a safe state first.
            try:
                await asyncio.shield(self.flight.safe_end(mission, "daemon stopping"))
            except Exception:
                log.exception("mission %s: the safe end at shutdown failed", mission.mission_id)
            raise
        except Exception as error:  # nothing escapes: a failed mission ends safely
            log.exception("mission %s failed", mission.mission_id)
            self.last_error = f"internal error: {error}"
            try:
                await self.flight.safe_end(mission, self.last_error)
            except Exception:
                log.exception("mission %s: the safe end failed too", mission.mission_id)
        finally:
            self._finish(mission)

    def _finish(self, mission: Mission) -> None:
        if self.state != MissionState.REJECTED:
            self.transition(MissionState.IDLE, "mission ended")
        else:
            self.transition(MissionState.IDLE, "ready for a new request")
        if mission.recorder is not None:
            self.last_recording = str(mission.recorder.path) if mission.recorder.path else None
            try:
                mission.recorder.close()
            except Exception as error:
                self.event("error", f"recording could not be closed: {error}")
            mission.recorder = None
        self.publish_status("mission ended")

    async def pump_telemetry(self) -> None:
        """Vehicle telemetry -> the mission recording and the ground link, for the daemon's life."""
        await self.telemetry.run()

    async def shutdown(self) -> None:
        """SIGTERM: the mission ends safely (hold, end action), the recording is closed."""
        task = self._mission_task
        if task is None or task.done():
            return
        assert self.mission is not None
        self.mission.end_action = self.config.mission.shutdown_action
        self.abort("daemon stopping (SIGTERM)")
        await asyncio.wait({task}, timeout=SHUTDOWN_GRACE_S)  # the task's own end, not ours
        if not task.done():
            task.cancel()
            # the mission's own end (HOLD first) runs inside the cancelled task; wait for it
            await asyncio.wait({task})


def answer_command(daemon: Daemon, command: Command) -> CommandReply:
    """The ``command`` queryable: status, plan, start, abort."""
    mission = daemon.mission
    name = command.command
    if command.mission_id is not None and (
        mission is None or mission.mission_id != command.mission_id
    ):
        return CommandReply.refused(
            name,
            "not_ready",
            f"mission {command.mission_id!r} is not the current mission"
            + ("" if mission is None else f" ({mission.mission_id})"),
            "mission_id",
        )
    mission_id = mission.mission_id if mission else None
    if name == "status":
        return CommandReply(ok=True, command=name, mission_id=mission_id, status=daemon.status())
    if name == "plan":
        plan = mission.plan_record if mission else None
        return CommandReply(ok=True, command=name, mission_id=mission_id, plan=plan)
    if name == "start":
        if mission is None or daemon.state not in (MissionState.PLANNING, MissionState.READY):
            return CommandReply.refused(
                name, "not_ready", f"nothing to start in state {daemon.state.value}"
            )
        mission.start_requested.set()
        daemon.event("info", "start commanded")
        return CommandReply(ok=True, command=name, mission_id=mission_id, status=daemon.status())
    if name == "abort":
        if mission is None:
            return CommandReply.refused(name, "not_ready", "no mission to abort")
        daemon.abort("abort commanded by the ground station")
        return CommandReply(ok=True, command=name, mission_id=mission_id, status=daemon.status())
    return CommandReply.refused(name, "unknown_command", f"unknown command {name!r}", "command")
