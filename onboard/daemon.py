"""The mission state machine: the only place that knows the order of events.

IDLE -> PLANNING -> READY -> PREFLIGHT -> ARMING -> TAKEOFF -> SURVEY -> FINISHING -> IDLE,
ABORTING from any airborne state (hold, then the end action), REJECTED with the reason.

It owns no math and no protocol: the survey room makes viewpoints, the planner runs in a
worker process, and the vehicle, the ground link and the recorder are seams (``Vehicle``,
``Bus``, ``Recorder``) so this file can be tested against scripted fakes and flown through
MAVSDK, Zenoh and MCAP unchanged. Every failure path ends in a commanded hold or the end
action and is recorded; the daemon itself never exits on a bad request or a failed mission.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import math
import time
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypeVar

import msgspec
import numpy as np

from onboard.comms.messages import (
    AttitudeRecord,
    BatteryRecord,
    CameraFeedback,
    Command,
    CommandReply,
    Event,
    FlightModeRecord,
    PlanPiece,
    PlanPredictionRecord,
    PlanRecord,
    PositionVelocityNedRecord,
    SetpointRecord,
    StateTransition,
    Status,
    SurveyReply,
    SurveyRequest,
    Telemetry,
    TriggerRecord,
    ViewpointRecord,
    ViewpointsRecord,
    new_mission_id,
)
from onboard.comms.server import Bus
from onboard.config import Config, G
from onboard.mission.request import RequestError, decode_request, task_for_request
from onboard.notify import SystemdNotifier
from onboard.planning.planfile import trajectory_from_plan_json
from onboard.planning.smoothing import smooth
from onboard.planning.trajectory import PiecewiseThrustTrajectory, SampledTrajectory
from onboard.planning_job import PlanningJob, run_planning_job
from onboard.preflight import PreflightFacts, check_preflight
from onboard.record import foxglove
from onboard.supervise import supervise
from onboard.survey.camera import Camera
from onboard.survey.errors import GeofenceError, SurveyError
from onboard.survey.geo import ned_to_geodetic
from onboard.tasking import SurveyTask
from onboard.vehicle.camera import (
    CameraTrigger,
    TriggerEvent,
    TriggerFeedback,
    make_backend,
    planned_viewpoints,
)
from onboard.vehicle.protocol import Health, Vehicle, VehicleError
from onboard.vehicle.streamer import SetpointRecord as StreamedSetpoint
from onboard.vehicle.streamer import SetpointStreamer, StopReason, StopRules
from onboard.vehicles import planner_airframe, vehicle_profile
from onboard.worker import WorkerError, run_in_worker

log = logging.getLogger("onboard.daemon")
T = TypeVar("T")

PREFLIGHT_HEALTH_WAIT_S = 10.0
TAKEOFF_CLIMB_M_S = 1.0  # PX4 climbs at ~1.4 m/s on TAKEOFF; budget conservatively
LAND_DESCENT_M_S = 0.7  # PX4's MPC_LAND_SPEED, the slowest part of a landing
SHUTDOWN_GRACE_S = 30.0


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


#: States in which the vehicle may be off the ground: leaving them goes through ABORTING.
AIRBORNE = frozenset(
    {MissionState.TAKEOFF, MissionState.SURVEY, MissionState.FINISHING, MissionState.ABORTING}
)


class Recorder(Protocol):
    """What the daemon needs of a mission recording (MCAP in flight, a list in tests)."""

    @property
    def path(self) -> Path | None: ...

    def write(self, topic: str, message: msgspec.Struct, log_time_ns: int | None = None) -> object: ...

    def close(self) -> object: ...


class LiveSink(Protocol):
    """Where recorded messages are also shown as they happen (``onboard.record.live``)."""

    def write(self, topic: str, message: msgspec.Struct, log_time_ns: int | None = None) -> object: ...


RecorderFactory = Callable[[str, Mapping[str, Mapping[str, str]]], Recorder]
PlannerRunner = Callable[[PlanningJob, float], Any]  # awaitable -> PLAN.json dict


async def _plan_in_worker(job: PlanningJob, time_limit_s: float) -> dict[str, Any]:
    return await run_in_worker(run_planning_job, job, time_limit_s=time_limit_s)


class MissionAborted(Exception):
    """Raised inside the mission task when it must stop; carries the reason."""


@dataclass
class Mission:
    mission_id: str
    request: SurveyRequest
    task: SurveyTask
    recorder: Recorder | None
    start_requested: asyncio.Event = field(default_factory=asyncio.Event)
    abort_requested: asyncio.Event = field(default_factory=asyncio.Event)
    abort_reason: str = ""
    plan_json: dict[str, Any] | None = None
    plan_record: PlanRecord | None = None
    viewpoint: int = 0
    survey_started_monotonic: float | None = None
    end_action: str = "land"


class Daemon:
    def __init__(
        self,
        config: Config,
        *,
        vehicle: Vehicle,
        bus: Bus,
        recorder_factory: RecorderFactory | None,
        cameras: Mapping[str, Camera],
        planner: PlannerRunner = _plan_in_worker,
        wall_clock: Callable[[], float] = time.time,
        live: LiveSink | None = None,
    ) -> None:
        self.config = config
        self.live = live  # the Foxglove live view: every recorded message, as it is recorded
        self.vehicle = vehicle
        self.bus = bus
        self.recorder_factory = recorder_factory
        self.cameras = cameras
        self.planner = planner
        self._streamer: SetpointStreamer | None = None
        self.wall_clock = wall_clock
        self.state = MissionState.IDLE
        self.mission: Mission | None = None
        self.last_error: str | None = None
        self.last_recording: str | None = None
        self._mission_task: asyncio.Task[None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self.transitions: list[StateTransition] = []

    # ---- status ------------------------------------------------------------------------

    def status(self, message: str | None = None) -> Status:
        mission = self.mission
        n = mission.task.grid.n_viewpoints if mission else 0
        progress, eta = 0.0, None
        if mission and mission.plan_record and mission.survey_started_monotonic is not None:
            duration = mission.plan_record.duration_s
            elapsed = time.monotonic() - mission.survey_started_monotonic
            progress = min(1.0, max(0.0, elapsed / duration)) if duration > 0 else 1.0
            eta = max(0.0, duration - elapsed)
        recording = None
        if mission and mission.recorder and mission.recorder.path:
            recording = str(mission.recorder.path)
        elif self.last_recording:
            recording = self.last_recording
        return Status(
            vehicle_id=self.config.vehicle_id,
            state=self.state.value,
            mission_id=mission.mission_id if mission else None,
            progress=progress,
            viewpoint=mission.viewpoint if mission else 0,
            viewpoints=n,
            eta_s=eta,
            last_error=self.last_error,
            recording=recording,
            message=message,
            time=self.wall_clock(),
        )

    def publish_status(self, message: str | None = None) -> None:
        status = self.status(message)
        self.bus.publish_status(status)
        self._record("/status", status)

    def event(self, kind: str, message: str, **data: Any) -> None:
        mission_id = self.mission.mission_id if self.mission else None
        record = Event(time=self.wall_clock(), kind=kind, message=message, mission_id=mission_id,
                       data=data or None)  # type: ignore[arg-type]
        self.bus.publish_event(record)
        self._record("/events", record)
        level = "warning" if kind == "warning" else "error" if kind == "error" else "info"
        log.log(logging.getLevelName(level.upper()), "%s", message)
        self._record("/log", foxglove.log(time.time_ns(), level, message, name="onboard.daemon"))

    def _record(self, topic: str, message: msgspec.Struct) -> None:
        if self.live is not None:
            self._tee_live(topic, message)
        mission = self.mission
        if mission is None or mission.recorder is None:
            return
        try:
            mission.recorder.write(topic, message)
        except Exception as error:  # a recording failure is reported, never fatal by itself
            self._recording_failed(error)

    def _tee_live(self, topic: str, message: msgspec.Struct) -> None:
        """The live view sees what the recording sees, mission or not; a failing view is
        switched off and said so once, and never touches the mission."""
        try:
            self.live.write(topic, message)  # type: ignore[union-attr]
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
        if to == self.state:
            return
        record = StateTransition(
            time=self.wall_clock(),
            from_state=self.state.value,
            to_state=to.value,
            reason=reason,
            mission_id=self.mission.mission_id if self.mission else None,
        )
        self.transitions.append(record)
        self.state = to
        self._record("/state", record)
        self.event("transition", f"{record.from_state} -> {record.to_state}: {reason}",
                   from_state=record.from_state, to_state=record.to_state)
        self.publish_status(reason)

    # ---- the ground link's handlers ------------------------------------------------------

    async def on_survey(self, payload: bytes) -> SurveyReply:
        """Answer at once; planning and flight follow on ``status``."""
        if self.state not in (MissionState.IDLE, MissionState.REJECTED):
            return SurveyReply.refused(
                "busy", f"mission {self.mission.mission_id if self.mission else '?'} is "
                f"{self.state.value}; abort it or wait for IDLE",
            )
        try:
            request = decode_request(payload, self.config.zenoh.max_request_bytes)
            task = task_for_request(request, self.config, self.cameras, self.home_lla())
        except RequestError as error:
            self.event("warning", f"survey request refused: {error}")
            return SurveyReply.refused(error.code, error.message, error.field)
        except SurveyError as error:
            code = "geofence" if isinstance(error, GeofenceError) else "invalid"
            self.event("warning", f"survey request refused: {error}")
            return SurveyReply.refused(code, error.message, error.field)  # type: ignore[arg-type]
        mission_id = new_mission_id(self.wall_clock())
        self.start_mission(mission_id, request, task, payload)
        return SurveyReply.ok(mission_id)

    async def on_command(self, command: Command) -> CommandReply:
        mission = self.mission
        if command.mission_id is not None and (
            mission is None or mission.mission_id != command.mission_id
        ):
            return CommandReply.refused(
                command.command, "not_ready",
                f"mission {command.mission_id} is not the current mission", "mission_id",
            )
        name = command.command
        mission_id = mission.mission_id if mission else None
        if name == "status":
            return CommandReply(ok=True, command=name, mission_id=mission_id, status=self.status())
        if name == "plan":
            plan = mission.plan_record if mission else None
            return CommandReply(ok=True, command=name, mission_id=mission_id, plan=plan)
        if name == "start":
            if mission is None or self.state not in (MissionState.PLANNING, MissionState.READY):
                return CommandReply.refused(
                    name, "not_ready", f"nothing to start in state {self.state.value}"
                )
            mission.start_requested.set()
            self.event("info", "start commanded")
            return CommandReply(ok=True, command=name, mission_id=mission_id, status=self.status())
        if name == "abort":
            if mission is None:
                return CommandReply.refused(name, "not_ready", "no mission to abort")
            self.abort("abort commanded by the ground station")
            return CommandReply(ok=True, command=name, mission_id=mission_id, status=self.status())
        return CommandReply.refused(name, "unknown_command", f"unknown command {name!r}", "command")

    # ---- mission lifecycle ---------------------------------------------------------------

    def home_lla(self) -> tuple[float, float, float] | None:
        """The origin of PX4's local frame (its home), once the autopilot has reported it."""
        return getattr(self.vehicle, "home_lla", None)

    def start_mission(
        self, mission_id: str, request: SurveyRequest, task: SurveyTask, raw: bytes
    ) -> None:
        recorder = None
        if self.recorder_factory is not None:
            metadata = {
                "request": {"json": raw.decode("utf-8", "replace"), "mission_id": mission_id},
                "config": {"json": msgspec.json.encode(self.config).decode()},
            }
            try:
                recorder = self.recorder_factory(mission_id, metadata)
            except Exception as error:
                self.last_error = f"recording could not start: {error}"
                self.event("error", self.last_error)
        self.mission = Mission(
            mission_id=mission_id,
            request=request,
            task=task,
            recorder=recorder,
            end_action=request.end_action or self.config.mission.end_action,
        )
        self.last_error = None
        self._record("/survey/request", request)
        self._record("/survey/viewpoints", self._viewpoints_record(self.mission))
        self.transition(MissionState.PLANNING, f"survey {mission_id} accepted")
        self._mission_task = asyncio.get_running_loop().create_task(
            self._run_mission(self.mission), name=f"mission-{mission_id}"
        )

    def abort(self, reason: str) -> None:
        mission = self.mission
        if mission is None or mission.abort_requested.is_set():
            return
        mission.abort_reason = reason
        mission.abort_requested.set()
        if self._streamer is not None:
            self._streamer.abort(reason)

    def _viewpoints_record(self, mission: Mission) -> ViewpointsRecord:
        grid = mission.task.grid
        home = mission.task.home if mission.task.home is not None else self.home_lla()
        return ViewpointsRecord(
            mission_id=mission.mission_id,
            viewpoints=[
                ViewpointRecord(index=i, position_ned=tuple(map(float, p)), max_speed=grid.v_blur)
                for i, p in enumerate(grid.viewpoints)
            ],
            altitude_m=grid.altitude_m,
            gsd_m=grid.gsd_m,
            v_blur=grid.v_blur,
            camera=mission.task.camera.name,
            home_lat_deg=home[0] if home else None,
            home_lon_deg=home[1] if home else None,
            home_alt_m=home[2] if home else None,
        )

    async def _run_mission(self, mission: Mission) -> None:
        try:
            await self._fly(mission)
        except asyncio.CancelledError:
            # Shutdown (SIGTERM) mid-mission: bring the vehicle to a safe state first.
            with contextlib.suppress(Exception):
                await asyncio.shield(self._safe_end(mission, "daemon stopping"))
            raise
        except Exception as error:  # nothing escapes: a failed mission ends safely
            log.exception("mission %s failed", mission.mission_id)
            self.last_error = f"internal error: {error}"
            with contextlib.suppress(Exception):
                await self._safe_end(mission, self.last_error)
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

    async def _safe_end(self, mission: Mission, reason: str) -> None:
        """Whatever state we are in, end in a commanded hold / end action if airborne."""
        if self.state in AIRBORNE or self.state == MissionState.ARMING:
            self.transition(MissionState.ABORTING, reason)
            await self._end_action(mission, hold_first=True)

    async def _end_action(self, mission: Mission, *, hold_first: bool) -> None:
        vehicle = self.vehicle
        if hold_first:
            try:
                await vehicle.hold()
                self.event("info", "HOLD commanded")
            except VehicleError as error:
                self.event("error", f"HOLD failed: {error}")
        action = mission.end_action
        try:
            if action == "land":
                await vehicle.land(wait=True)
            elif action == "rtl":
                await vehicle.rtl()
            elif not hold_first:
                await vehicle.hold()
            self.event("info", f"end action {action} done")
        except VehicleError as error:
            self.last_error = f"end action {action} failed: {error}"
            self.event("error", self.last_error)
            with contextlib.suppress(VehicleError):
                await vehicle.hold()

    async def _fly(self, mission: Mission) -> None:
        # PLANNING
        job = self._planning_job(mission)
        planning = await _unless_aborted(
            mission, self.planner(job, self.config.planner.time_limit_s)
        )
        if planning is None:  # abort while planning: the worker is killed, nothing flies
            self.last_error = mission.abort_reason
            return
        try:
            plan_json = planning.result()
        except WorkerError as error:
            self._reject(f"planning failed ({error.kind}): {error}")
            return
        mission.plan_json = plan_json
        mission.plan_record = _plan_record(mission.mission_id, plan_json, job)
        self._record("/survey/plan", mission.plan_record)
        trajectory = trajectory_from_plan_json(plan_json)
        samples = trajectory.sample(np.linspace(0.0, trajectory.duration, 500)).position
        self._record("/path/planned", foxglove.planned_path(time.time_ns(), samples.tolist()))
        self.transition(
            MissionState.READY,
            f"planned {plan_json['duration_s']:.1f} s through {len(job.waypoints_ned)} "
            f"viewpoints with {plan_json['method']} ({plan_json['status']})",
        )
        # READY: wait for start (or fly at once when the request said so)
        if not mission.request.start:
            started = await _unless_aborted(mission, mission.start_requested.wait())
            if started is None:
                self.last_error = mission.abort_reason
                self.transition(MissionState.IDLE, f"aborted before flight: {mission.abort_reason}")
                return
        if mission.abort_requested.is_set():
            self.last_error = mission.abort_reason
            return
        await self._fly_survey(mission, self._trajectory_to_fly(mission, trajectory))

    def _reject(self, reason: str) -> None:
        self.last_error = reason
        self.transition(MissionState.REJECTED, reason)

    def _planning_job(self, mission: Mission) -> PlanningJob:
        grid = mission.task.grid
        limits = mission.task.limits
        start = self.expected_hover_position()
        profile = vehicle_profile(self.config)
        airframe = planner_airframe(self.config, profile)
        u_max = min(limits.u_max, airframe.u_max)
        return PlanningJob(
            waypoints_ned=grid.viewpoints.tolist(),
            start_position_ned=list(start),
            u_max=u_max,
            v_max=limits.v_max,
            v_max_up=airframe.v_max_up,
            v_max_down=airframe.v_max_down,
            drag_per_s=airframe.drag_per_s,
            tilt_max_deg=_hover_tilt(airframe.tilt_max_deg, u_max),
            v_max_horizontal=airframe.v_max_horizontal,
            v_blur=limits.v_blur,
            switching_points=self.config.planner.switching_points,
            min_thrust_up=self.config.limits.min_thrust_up,
            time_limit_s=self.config.planner.time_limit_s,
            predictor_params=profile.px4_params(),
            passage_speed_target=self.config.planner.passage_speed_target,
            max_replans=self.config.planner.max_replans,
            speed_cap=self.config.planner.speed_cap,
        )

    def expected_hover_position(self) -> tuple[float, float, float]:
        """Where the vehicle will hover after take-off: above where it stands now."""
        snap = self.vehicle.telemetry
        north, east, _down = snap.position_ned
        if not (math.isfinite(north) and math.isfinite(east)):
            north, east = 0.0, 0.0
        return (float(north), float(east), -self.config.vehicle.takeoff_altitude_m)

    def _trajectory_to_fly(
        self, mission: Mission, trajectory: PiecewiseThrustTrajectory
    ) -> SampledTrajectory:
        """The plan as flown: its pieces, or the paper's 4th-order smoothing of them."""
        if not self.config.planner.smoothing:
            return trajectory
        smoothed = smooth(trajectory)
        samples = smoothed.sample(np.linspace(0.0, smoothed.duration, 2000))
        needed = float(np.max(np.linalg.norm(samples.acceleration - trajectory.gravity, axis=1)))
        self.event(
            "warning" if needed > mission.task.limits.u_max else "info",
            f"flying the smoothed trajectory: it needs {needed:.1f} N/kg of thrust "
            f"(planned with u_max {mission.task.limits.u_max:g})",
        )
        return smoothed

    def preflight_facts(
        self, mission: Mission, trajectory: SampledTrajectory, health: Health | None,
        camera_problem: str | None,
    ) -> PreflightFacts:
        samples = trajectory.sample(np.linspace(0.0, trajectory.duration, 400)).position
        snap = self.vehicle.telemetry
        takeoff_s = self.config.vehicle.takeoff_altitude_m / TAKEOFF_CLIMB_M_S + 5.0
        end_s = mission.task.grid.altitude_m / LAND_DESCENT_M_S + 10.0
        return PreflightFacts(
            connected=math.isfinite(snap.last_telemetry_s)
            and time.monotonic() - snap.last_telemetry_s < 2.0,
            local_position_ok=bool(health and health.local_position_ok),
            global_position_ok=bool(health and health.global_position_ok),
            home_position_ok=bool(health and health.home_position_ok),
            armable=bool(health and health.armable),
            armed=snap.armed,
            in_air=snap.in_air,
            battery_percent=snap.battery_percent,
            planned_flight_s=takeoff_s + trajectory.duration + end_s,
            path_ned=samples,
            camera_problem=camera_problem,
            other_mission_active=False,
        )

    # ---- the flight ----------------------------------------------------------------------

    async def _fly_survey(self, mission: Mission, trajectory: SampledTrajectory) -> None:
        config = self.config
        vehicle = self.vehicle
        trigger = CameraTrigger(
            vehicle,
            make_backend(config.camera.backend, vehicle, config.camera.component_id),
            latency_s=config.camera.latency_s,
            tracking_lag_s=config.camera.tracking_lag_s,
            link_latency_s=config.camera.link_latency_s,
            crossing_window_s=config.camera.crossing_window_s,
            miss_tolerance_m=config.camera.miss_tolerance_m,
            on_trigger=lambda event: self._on_trigger(mission, event),
            on_feedback=self._on_camera_feedback,
        )
        try:  # before anything arms: a plan the camera cannot use is refused, not flown
            viewpoints = planned_viewpoints(
                trajectory, trajectory.waypoint_times, mission.task.grid.viewpoints.tolist()
            )
        except ValueError as error:
            self._reject(f"camera: the plan's viewpoints are unusable ({error})")
            return
        # PREFLIGHT: every check, the complete list of failures, before anything arms.
        self.transition(MissionState.PREFLIGHT, "start")
        health: Health | None = None
        try:
            health = await asyncio.wait_for(vehicle.wait_healthy(), timeout=PREFLIGHT_HEALTH_WAIT_S)
        except (VehicleError, asyncio.TimeoutError):
            health = getattr(vehicle, "health", None)
        camera_problem = None
        try:
            await asyncio.wait_for(trigger.preflight(), timeout=config.vehicle.command_timeout_s)
        except (VehicleError, asyncio.TimeoutError) as error:
            camera_problem = f"camera: {error or 'no answer'}"
        result = check_preflight(config, self.preflight_facts(mission, trajectory, health, camera_problem))
        if not result.ok:
            self._reject(f"preflight failed: {result.summary()}")
            return
        if mission.abort_requested.is_set():
            self.last_error = mission.abort_reason
            return
        if mission.task.home is None and self.home_lla() is not None:
            # The request came before the autopilot's home did: say now where the NED
            # viewpoints are on the map (the analysis and the geotags read the last record).
            self._record("/survey/viewpoints", self._viewpoints_record(mission))
        # ARMING
        self.transition(MissionState.ARMING, "preflight passed")
        try:
            await vehicle.arm()
        except VehicleError as error:
            await self._abort_flight(mission, f"arming failed: {error}")
            return
        # TAKEOFF
        self.transition(MissionState.TAKEOFF, f"to {config.vehicle.takeoff_altitude_m:g} m")
        takeoff = await _unless_aborted(mission, vehicle.takeoff(config.vehicle.takeoff_altitude_m))
        if takeoff is None:
            await self._abort_flight(mission, mission.abort_reason)
            return
        try:
            takeoff.result()
        except VehicleError as error:
            await self._abort_flight(mission, f"takeoff failed: {error}")
            return
        # SURVEY
        streamer = SetpointStreamer(
            vehicle,
            rate_hz=config.vehicle.setpoint_rate_hz,
            preroll_s=config.vehicle.offboard_preroll_s,
            rules=StopRules(telemetry_timeout_s=config.vehicle.telemetry_timeout_s),
            hold_timeout_s=config.vehicle.command_timeout_s * 6,
            on_setpoint=self._on_setpoint,
            on_stop=self._on_stream_stop,
        )
        self._streamer = streamer
        self.transition(MissionState.SURVEY, f"{mission.task.grid.n_viewpoints} viewpoints")
        mission.survey_started_monotonic = time.monotonic() + config.vehicle.offboard_preroll_s
        stream = asyncio.ensure_future(
            streamer.run(trajectory, yaw_deg=mission.task.grid.camera_yaw_deg)
        )
        triggers = asyncio.ensure_future(
            trigger.run(streamer, viewpoints)
        )
        watch = asyncio.ensure_future(self._watch_survey(mission, streamer, trajectory))
        try:
            outcome = await stream
        finally:
            self._streamer = None
            watch.cancel()
            with contextlib.suppress(BaseException):
                await triggers
        fired = sum(1 for e in trigger.events if e.accepted is not False)
        missed = sum(1 for e in trigger.events if e.missed)
        self.event("info", f"survey stream stopped: {outcome.reason.value} ({outcome.detail}); "
                   f"{fired}/{mission.task.grid.n_viewpoints} triggers, {missed} missed; "
                   f"measured lag {trigger.measured_lag_s:.2f} s; setpoint period p99 "
                   f"{outcome.stats.p99_s * 1e3:.1f} ms, max {outcome.stats.max_s * 1e3:.1f} ms, "
                   f"{outcome.stats.missed_deadlines} deadlines skipped", reason=outcome.reason.value)
        if outcome.reason == StopReason.COMPLETED:
            self.transition(MissionState.FINISHING, f"survey flown; end action {mission.end_action}")
            await self._end_action(mission, hold_first=False)
            return
        if outcome.reason == StopReason.MODE_LEFT_OFFBOARD:
            # A pilot (or PX4's own failsafe) has the vehicle: never fight it.
            self.last_error = f"survey stopped: {outcome.detail}"
            self.transition(MissionState.ABORTING, f"{outcome.detail}; vehicle left to the pilot")
            return
        # The streamer's own stop (telemetry silent, a send error) is the cause; an abort
        # requested while it was already stopping (the watch, a command) is not.
        reason = (
            mission.abort_reason or f"survey stopped: {outcome.detail}"
            if outcome.reason == StopReason.ABORTED
            else f"survey stopped: {outcome.detail}"
        )
        self.last_error = reason
        self.transition(MissionState.ABORTING, reason)
        await self._end_action(mission, hold_first=not outcome.hold.acked)

    async def _abort_flight(self, mission: Mission, reason: str) -> None:
        self.last_error = reason
        self.transition(MissionState.ABORTING, reason)
        snap = self.vehicle.telemetry
        if snap.in_air:
            await self._end_action(mission, hold_first=True)
        elif snap.armed:
            with contextlib.suppress(VehicleError):
                await self.vehicle.disarm()

    async def _watch_survey(
        self, mission: Mission, streamer: SetpointStreamer, trajectory: SampledTrajectory
    ) -> None:
        """Abort on a tracking error or battery the mission cannot afford."""
        limit = self.config.vehicle.max_tracking_error_m
        while True:
            await asyncio.sleep(0.1)
            if streamer.stopped.is_set():
                # Stopped streams are judged by their stop reason: the trajectory clock runs
                # on while telemetry is stale (link lost), which is no tracking error.
                return
            if streamer.stalled():
                # The daemon itself was frozen: the streamer stops on the stall when it next
                # wakes. A tracking error measured now is only the stall's echo (the plan ran
                # on, the vehicle did not), and would name the wrong cause.
                continue
            snap = self.vehicle.telemetry
            # The plan where it was when the position was measured: a position that is late
            # (a link dropping, its silence not yet ruled on) is no tracking error.
            measured = snap.position_time_s if math.isfinite(snap.position_time_s) else None
            t = streamer.trajectory_time(measured)
            if t is not None and math.isfinite(snap.position_ned[0]):
                planned = trajectory.sample(min(max(t, 0.0), trajectory.duration)).position
                error = math.dist(snap.position_ned, planned)
                if error > limit:
                    self.abort(f"tracking error {error:.1f} m above vehicle.max_tracking_error_m = {limit:g} m")
                    return
            if math.isfinite(snap.battery_percent) and snap.battery_percent < self.config.battery.abort_percent:
                self.abort(f"battery {snap.battery_percent:.0f} % below battery.abort_percent")
                return

    # ---- recording callbacks ---------------------------------------------------------------

    def _on_stream_stop(self, reason: StopReason, detail: str) -> None:
        # At the moment it stops, before the HOLD (which can take seconds on a lost link):
        # the ground station hears of it at once, and the recording has when.
        self.event("warning" if reason != StopReason.COMPLETED else "info",
                   f"setpoint stream stopped: {reason.value} ({detail})", reason=reason.value)

    def _on_setpoint(self, record: StreamedSetpoint) -> None:
        self._record(
            "/setpoint",
            SetpointRecord(
                t=record.t_traj,
                position_ned=record.position,
                velocity_ned=record.velocity,
                acceleration_ned=record.acceleration,
                send_time=record.sent_utc_s,
                late_s=record.sent_monotonic_s - record.deadline_s,
            ),
        )

    def _on_trigger(self, mission: Mission, event: TriggerEvent) -> None:
        mission.viewpoint = max(mission.viewpoint, event.index + 1)
        planned = mission.task.grid.viewpoints[event.index]
        self._record(
            "/camera/trigger",
            TriggerRecord(
                viewpoint=event.index,
                planned_time=event.t_viewpoint,
                actual_time=event.t_fire_actual,
                send_time=event.fired_utc_s,
                position_ned=_finite3(event.position_ned),
                velocity_ned=_finite3(event.velocity_ned),
                speed=event.speed if math.isfinite(event.speed) else None,
                planned_position_ned=tuple(map(float, planned)),
                backend=event.backend,
                ok=event.accepted is not False,
                error=None if event.accepted is not False else event.result,
                fired_by=event.fired_by,
                exposure_time=_finite_or_none(event.t_exposure),
                planned_velocity_ned=_finite3(event.planned_velocity_ned),
                along_m=_finite_or_none(event.along_m),
                across_m=_finite_or_none(event.across_m),
                lag_s=_finite_or_none(event.lag_s),
            ),
        )
        n = mission.task.grid.n_viewpoints
        if event.missed:
            self.event("warning", f"viewpoint {event.index + 1}/{n} missed: {event.reason}",
                       viewpoint=event.index)
        else:
            self.event("trigger", f"viewpoint {event.index + 1}/{n} ({event.fired_by})",
                       viewpoint=event.index,
                       speed=event.speed if math.isfinite(event.speed) else None)
        self.publish_status()

    def _on_camera_feedback(self, feedback: TriggerFeedback) -> None:
        self._record(
            "/camera/feedback",
            CameraFeedback(time=self.wall_clock(), seq=feedback.seq, time_usec=feedback.time_usec,
                           viewpoint=feedback.index),
        )

    # ---- the daemon's own life -------------------------------------------------------------

    async def pump_telemetry(self) -> None:
        """Vehicle telemetry -> the mission recording and the ground link, for the daemon's life."""
        await supervise(
            self._pump_positions(),
            self._pump_attitudes(),
            self._pump_batteries(),
            self._pump_modes(),
            self._pump_status_texts(),
        )

    async def _pump_positions(self) -> None:
        async for snap in self.vehicle.positions():
            now = self.wall_clock()
            self._record("/telemetry/position_velocity_ned", PositionVelocityNedRecord(
                time=now, position_ned=snap.position_ned, velocity_ned=snap.velocity_ned))
            attitude = foxglove.quaternion_from_euler_deg(*snap.attitude_euler_deg)
            pose = foxglove.pose(time.time_ns(), snap.position_ned, attitude)
            if pose is not None:
                self._record("/pose", pose)
            lla = self._lla(snap.position_ned)
            if lla is not None:
                fix = foxglove.location(time.time_ns(), *lla)
                if fix is not None:
                    self._record("/location", fix)
            self.bus.publish_telemetry(Telemetry(
                time=now, position_ned=_finite3(snap.position_ned),
                velocity_ned=_finite3(snap.velocity_ned),
                latitude_deg=lla[0] if lla else None, longitude_deg=lla[1] if lla else None,
                absolute_altitude_m=lla[2] if lla else None,
                battery_percent=snap.battery_percent if math.isfinite(snap.battery_percent) else None,
                flight_mode=snap.flight_mode.value, armed=snap.armed, in_air=snap.in_air,
            ))

    def _lla(self, position_ned: tuple[float, float, float]) -> tuple[float, float, float] | None:
        home = self.home_lla()
        if home is None or not all(math.isfinite(v) for v in position_ned):
            return None
        lat, lon, alt = ned_to_geodetic(np.asarray(position_ned), home)
        return float(lat), float(lon), float(alt)

    async def _pump_attitudes(self) -> None:
        async for roll, pitch, yaw in self.vehicle.attitudes():
            self._record("/telemetry/attitude", AttitudeRecord(
                time=self.wall_clock(), roll_deg=roll, pitch_deg=pitch, yaw_deg=yaw))

    async def _pump_batteries(self) -> None:
        async for percent in self.vehicle.batteries():
            self._record("/telemetry/battery", BatteryRecord(
                time=self.wall_clock(), remaining_percent=percent if math.isfinite(percent) else None,
                voltage_v=_finite_or_none(self.vehicle.telemetry.battery_voltage_v)))

    async def _pump_modes(self) -> None:
        async for mode in self.vehicle.flight_modes():
            snap = self.vehicle.telemetry
            self._record("/telemetry/flight_mode", FlightModeRecord(
                time=self.wall_clock(), flight_mode=mode.value, armed=snap.armed, in_air=snap.in_air))

    async def _pump_status_texts(self) -> None:
        async for text in self.vehicle.status_texts():
            level = {"EMERGENCY": "fatal", "ALERT": "fatal", "CRITICAL": "error", "ERROR": "error",
                     "WARNING": "warning", "NOTICE": "info", "INFO": "info"}.get(text.severity, "debug")
            self._record("/log", foxglove.log(time.time_ns(), level, text.text, name="px4"))

    async def watchdog(self, notifier: SystemdNotifier) -> None:
        """WATCHDOG=1 only while the loop turns and the streamer (if flying) keeps its beat."""
        interval = notifier.watchdog_interval_s
        if interval is None:
            return
        last_sent = -1
        while True:
            await asyncio.sleep(interval / 3.0)
            streamer = self._streamer
            healthy = True
            if streamer is not None and not streamer.stopped.is_set():
                # A live stream must have sent something since the last beat.
                healthy = streamer.sent > last_sent
                last_sent = streamer.sent
            else:
                last_sent = -1
            if healthy:
                notifier.watchdog()
            notifier.status(f"{self.state.value}" + (
                f" {self.mission.mission_id} {self.mission.viewpoint}/{self.mission.task.grid.n_viewpoints}"
                if self.mission else ""))

    async def shutdown(self) -> None:
        """SIGTERM: the mission ends safely (hold, end action), the recording is closed."""
        task = self._mission_task
        if task is not None and not task.done():
            assert self.mission is not None
            self.mission.end_action = self.config.mission.shutdown_action
            self.abort("daemon stopping (SIGTERM)")
            with contextlib.suppress(asyncio.TimeoutError, asyncio.CancelledError):
                await asyncio.wait_for(asyncio.shield(task), timeout=SHUTDOWN_GRACE_S)
            if not task.done():
                task.cancel()
                with contextlib.suppress(BaseException):
                    await task


async def _unless_aborted(mission: Mission, awaitable: Awaitable[T]) -> asyncio.Future[T] | None:
    """``awaitable``'s finished future, or None if the mission was aborted first (then the
    awaitable is cancelled: a planner worker is killed, a take-off wait given up)."""
    task = asyncio.ensure_future(awaitable)
    aborted = asyncio.ensure_future(mission.abort_requested.wait())
    try:
        await asyncio.wait({task, aborted}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        aborted.cancel()
    if task.done():
        return task
    task.cancel()
    with contextlib.suppress(BaseException):
        await task
    return None


def _hover_tilt(tilt_max_deg: float | None, u_max: float) -> float | None:
    """The tilt cone a plan at ``u_max`` can use: a request's lighter thrust (the paper's
    10.5 N/kg) cannot hold altitude at the profile's tilt, so its cone is where it can."""
    if tilt_max_deg is None:
        return None
    return min(tilt_max_deg, math.degrees(math.acos(min(G / u_max, 1.0))) * 0.999)


def _finite3(values: tuple[float, float, float]) -> tuple[float, float, float] | None:
    return values if all(math.isfinite(v) for v in values) else None


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _plan_record(mission_id: str, plan_json: Mapping[str, Any], job: PlanningJob) -> PlanRecord:
    return PlanRecord(
        mission_id=mission_id,
        start_position=tuple(plan_json["start"]["position_ned"]),
        start_velocity=tuple(plan_json["start"]["velocity_ned"]),
        gravity=tuple(plan_json["gravity_ned"]),
        pieces=[PlanPiece(dt=p["dt"], thrust=tuple(p["thrust_ned"])) for p in plan_json["pieces"]],
        waypoint_piece_index=list(plan_json["waypoint_piece_index"]),
        waypoint_times=list(plan_json["waypoint_times_s"]),
        duration_s=float(plan_json["duration_s"]),
        method=str(plan_json["method"]),
        solve_time_s=float(plan_json["timings_s"]["total"]),
        u_max=job.u_max,
        v_max=job.v_max,
        v_blur=job.v_blur,
        notes=list(plan_json.get("notes", [])),
        drag_per_s=float(plan_json.get("drag_per_s", 0.0)),
        prediction=None if "prediction" not in plan_json
        else msgspec.convert(plan_json["prediction"], PlanPredictionRecord),
    )
