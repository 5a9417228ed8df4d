"""The flight sequence: one coroutine per state, PLANNING to FINISHING.

Each coroutine returns True to go on or False when the mission ends there (rejected,
aborted, or handed to the end action); the daemon's mission task runs them in order and
turns anything they raise into a commanded hold or the end action. The survey's children
(the 50 Hz stream, the camera triggers, the tracking and battery watch) run under one
supervisor: none outlives the survey, and a crash of one is never lost.
"""

from __future__ import annotations

import asyncio
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from onboard.config import Config
from onboard.constants import GRAVITY_NED
from onboard.mission.planner import SMOOTHED_KEY, PlanningJob, WorkerError, smoothed_trajectory
from onboard.mission.preflight import PATH_SAMPLES, check_preflight, preflight_facts
from onboard.mission.records import plan_record
from onboard.mission.states import Mission, MissionState
from onboard.mission.supervise import unless_set
from onboard.mission.survey_run import SurveyRun
from onboard.planning.planfile import trajectory_from_plan_json
from onboard.planning.trajectory import SampledTrajectory
from onboard.record import foxglove
from onboard.tasking import SurveyTask
from onboard.vehicle.camera import PlannedViewpoint, planned_viewpoints
from onboard.vehicle.protocol import FlightMode, Health, Vector3, VehicleError
from onboard.vehicles import planner_airframe, vehicle_profile

if TYPE_CHECKING:
    from onboard.mission.daemon import Daemon

PREFLIGHT_HEALTH_WAIT_S = 10.0
#: How long HOLD may take to show: CURRENT_MODE shows it within ~70 ms (vehicle/link.py);
#: where PX4 refuses that stream, HEARTBEAT's 1 Hz does, so two periods and a margin.
HOLD_SEEN_S = 2.5
#: samples of the planned path drawn in Foxglove's 3D panel
PLANNED_PATH_SAMPLES = 500


def hover_tilt(tilt_max_deg: float | None, u_max: float) -> float | None:
    """The tilt cone a plan at ``u_max`` can use: a request's lighter thrust (the paper's
    10.5 N/kg) cannot hold altitude at the profile's tilt, so its cone is where it can."""
    if tilt_max_deg is None:
        return None
    g = GRAVITY_NED[2]
    return min(tilt_max_deg, math.degrees(math.acos(min(g / u_max, 1.0))) * 0.999)


def planning_job(config: Config, task: SurveyTask, start: Vector3) -> PlanningJob:
    """The worker's job for ``task``, flown from ``start`` with the configured airframe."""
    limits = task.limits
    profile = vehicle_profile(config)
    airframe = planner_airframe(config, profile)
    u_max = min(limits.u_max, airframe.u_max)
    return PlanningJob(
        waypoints_ned=task.grid.viewpoints.tolist(),
        start_position_ned=list(start),
        u_max=u_max,
        v_max=limits.v_max,
        v_max_up=airframe.v_max_up,
        v_max_down=airframe.v_max_down,
        drag_per_s=airframe.drag_per_s,
        tilt_max_deg=hover_tilt(airframe.tilt_max_deg, u_max),
        v_max_horizontal=airframe.v_max_horizontal,
        v_blur=limits.v_blur,
        switching_points=config.planner.switching_points,
        min_thrust_up=config.limits.min_thrust_up,
        time_limit_s=config.planner.time_limit_s,
        predictor_params=profile.px4_params(),
        passage_speed_target=config.planner.passage_speed_target,
        max_replans=config.planner.max_replans,
        speed_cap=config.planner.speed_cap,
        smoothing=config.planner.smoothing,
    )


class FlightSequence:
    def __init__(self, daemon: Daemon) -> None:
        self.d = daemon

    async def fly(self, mission: Mission) -> None:
        if not await self.plan(mission):
            return
        assert mission.flown is not None
        if not await self.ready(mission):
            return
        viewpoints = self.viewpoints(mission, mission.flown)
        if viewpoints is None:
            return
        survey = SurveyRun(self.d, mission, mission.flown, viewpoints)
        if not await self.preflight(mission, survey):
            return
        if await self.arm(mission) and await self.takeoff(mission):
            await survey.fly()

    def _aborted(self, mission: Mission) -> bool:
        if mission.abort_requested.is_set():
            self.d.fail(mission.abort_reason)
            return True
        return False

    # ---- PLANNING -----------------------------------------------------------------------

    async def plan(self, mission: Mission) -> bool:
        config = self.d.config
        job = planning_job(config, mission.task, self.expected_hover_position())
        planning = await unless_set(
            mission.abort_requested, self.d.planner(job, config.planner.time_limit_s)
        )
        if planning is None:  # abort while planning: the worker is killed, nothing flies
            self.d.fail(mission.abort_reason)
            return False
        try:
            plan_json = planning.result()
        except WorkerError as error:
            self.d.reject(f"planning failed ({error.kind}): {error}")
            return False
        mission.plan_json = plan_json
        mission.plan_record = plan_record(mission.mission_id, plan_json, job)
        self.d.record(mission.plan_record)
        pieces = trajectory_from_plan_json(plan_json)
        samples = pieces.sample(np.linspace(0.0, pieces.duration, PLANNED_PATH_SAMPLES)).position
        self.d.record(foxglove.planned_path(self.d.clock.wall_ns(), samples.tolist()))
        mission.flown = self.trajectory_to_fly(mission, plan_json, pieces)
        self.d.transition(
            MissionState.READY,
            f"planned {plan_json['duration_s']:.1f} s through {len(job.waypoints_ned)} "
            f"viewpoints with {plan_json['method']} ({plan_json['status']})",
        )
        return True

    def expected_hover_position(self) -> Vector3:
        """Where the vehicle will hover after take-off: above where it stands now."""
        north, east, _down = self.d.vehicle.telemetry.position_ned
        if not (math.isfinite(north) and math.isfinite(east)):
            north, east = 0.0, 0.0
        return (float(north), float(east), -self.d.config.vehicle.takeoff_altitude_m)

    def trajectory_to_fly(
        self, mission: Mission, plan_json: dict[str, Any], pieces: SampledTrajectory
    ) -> SampledTrajectory:
        """The plan as flown: its pieces, or the paper's 4th-order smoothing of them, which
        the planner worker computed (no smoothing math runs on the event loop)."""
        if not self.d.config.planner.smoothing:
            return pieces
        smoothed = plan_json.get(SMOOTHED_KEY)
        if smoothed is None:
            raise RuntimeError("planner.smoothing is on but the planner returned no smoothing")
        needed = float(smoothed["thrust_needed"])
        u_max = mission.task.limits.u_max
        self.d.event(
            "warning" if needed > u_max else "info",
            f"flying the smoothed trajectory: it needs {needed:.1f} N/kg of thrust "
            f"(planned with u_max {u_max:g})",
        )
        return smoothed_trajectory(smoothed)

    # ---- READY ----------------------------------------------------------------------------

    async def ready(self, mission: Mission) -> bool:
        """Wait for start (or fly at once when the request said so)."""
        if not mission.request.start:
            started = await unless_set(mission.abort_requested, mission.start_requested.wait())
            if started is None:
                self.d.fail(mission.abort_reason)
                self.d.transition(
                    MissionState.IDLE, f"aborted before flight: {mission.abort_reason}"
                )
                return False
        return not self._aborted(mission)

    def viewpoints(
        self, mission: Mission, trajectory: SampledTrajectory
    ) -> list[PlannedViewpoint] | None:
        """Before anything arms: a plan the camera cannot use is refused, not flown."""
        try:
            return planned_viewpoints(
                trajectory,
                [float(t) for t in trajectory.waypoint_times],
                mission.task.grid.viewpoints.tolist(),
            )
        except ValueError as error:
            self.d.reject(f"camera: the plan's viewpoints are unusable ({error})")
            return None

    # ---- PREFLIGHT ------------------------------------------------------------------------

    async def preflight(self, mission: Mission, survey: SurveyRun) -> bool:
        """Every check, the complete list of failures, before anything arms."""
        d, vehicle, trajectory = self.d, self.d.vehicle, survey.trajectory
        d.transition(MissionState.PREFLIGHT, "start")
        health: Health | None = None
        try:
            health = await asyncio.wait_for(vehicle.wait_healthy(), timeout=PREFLIGHT_HEALTH_WAIT_S)
        except (VehicleError, asyncio.TimeoutError):
            health = vehicle.health
        camera_problem = await survey.camera_preflight()
        path = trajectory.sample(np.linspace(0.0, trajectory.duration, PATH_SAMPLES)).position
        facts = preflight_facts(
            d.config,
            vehicle.telemetry,
            d.clock.monotonic(),
            survey_s=trajectory.duration,
            survey_altitude_m=mission.task.grid.altitude_m,
            path_ned=path,
            health=health,
            camera_problem=camera_problem,
        )
        result = check_preflight(d.config, facts)
        if not result.ok:
            d.reject(f"preflight failed: {result.summary()}")
            return False
        if self._aborted(mission):
            return False
        if mission.task.home is None and d.home_lla() is not None:
            # The request came before the autopilot's home did: say now where the NED
            # viewpoints are on the map (the analysis and the geotags read the last record).
            d.record(d.viewpoints_record(mission))
        return True

    # ---- ARMING, TAKEOFF ------------------------------------------------------------------

    async def arm(self, mission: Mission) -> bool:
        self.d.transition(MissionState.ARMING, "preflight passed")
        try:
            await self._hold_before_arming()
            await self.d.vehicle.arm()
        except VehicleError as error:
            await self.abort_flight(mission, f"arming failed: {error}")
            return False
        return True

    async def _hold_before_arming(self) -> None:
        """PX4 arms only in a mode that can run and does not prevent arming, and after a
        landing it is back in the user's last mode that did not (Commander's onDisarm).
        Where PX4's failsafe landed the vehicle out of OFFBOARD (offboard loss, a link that
        never carried our HOLD, a daemon restarted in flight) that is OFFBOARD, which cannot
        run without a setpoint stream: the next mission's arming was refused (measured on
        PX4 v1.16 SITL). HOLD, always accepted on the ground, is commanded first and awaited
        as the telemetry shows it (:data:`HOLD_SEEN_S`); if it does not show in time,
        arming's own answer says why."""
        vehicle, clock = self.d.vehicle, self.d.clock

        def mode() -> FlightMode:
            return vehicle.telemetry.flight_mode

        if mode() is FlightMode.HOLD:
            return
        was = mode().value
        await vehicle.hold()
        self.d.event("info", f"HOLD commanded before arming (the mode was {was})")
        deadline = clock.monotonic() + HOLD_SEEN_S
        while mode() is not FlightMode.HOLD and clock.monotonic() < deadline:
            await clock.sleep(0.05)

    async def takeoff(self, mission: Mission) -> bool:
        altitude = self.d.config.vehicle.takeoff_altitude_m
        self.d.transition(MissionState.TAKEOFF, f"to {altitude:g} m")
        takeoff = await unless_set(mission.abort_requested, self.d.vehicle.takeoff(altitude))
        if takeoff is None:
            await self.abort_flight(mission, mission.abort_reason)
            return False
        try:
            takeoff.result()
        except VehicleError as error:
            await self.abort_flight(mission, f"takeoff failed: {error}")
            return False
        return True

    # ---- ABORTING and the end -------------------------------------------------------------

    async def abort_flight(self, mission: Mission, reason: str) -> None:
        self.d.fail(reason)
        self.d.transition(MissionState.ABORTING, reason)
        snap = self.d.vehicle.telemetry
        if snap.in_air:
            await self.end_action(mission, hold_first=True)
        elif snap.armed:
            try:
                await self.d.vehicle.disarm()
            except VehicleError as error:
                self.d.event("error", f"disarm failed: {error}")

    async def safe_end(self, mission: Mission, reason: str) -> None:
        """Whatever state we are in, end in a commanded hold / end action if airborne."""
        if self.d.state in (
            MissionState.ARMING,
            MissionState.TAKEOFF,
            MissionState.SURVEY,
            MissionState.FINISHING,
            MissionState.ABORTING,
        ):
            self.d.transition(MissionState.ABORTING, reason)
            await self.end_action(mission, hold_first=True)

    async def end_action(self, mission: Mission, *, hold_first: bool) -> None:
        vehicle = self.d.vehicle
        if hold_first:
            try:
                await vehicle.hold()
                self.d.event("info", "HOLD commanded")
            except VehicleError as error:
                self.d.event("error", f"HOLD failed: {error}")
        action = mission.end_action
        try:
            if action == "land":
                await vehicle.land(wait=True)
            elif action == "rtl":
                await vehicle.rtl()
            elif not hold_first:
                await vehicle.hold()
            self.d.event("info", f"end action {action} done")
        except VehicleError as error:
            self.d.fail(f"end action {action} failed: {error}")
            self.d.event("error", f"end action {action} failed: {error}")
            await self._fallback_hold()

    async def _fallback_hold(self) -> None:
        try:
            await self.d.vehicle.hold()
            self.d.event("warning", "HOLD commanded after the failed end action")
        except VehicleError as error:
            self.d.event("error", f"HOLD after the failed end action failed too: {error}")
