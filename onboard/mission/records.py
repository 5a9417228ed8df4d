"""The mission's message builders: plan, viewpoints, setpoints, triggers, as recorded.

Pure functions from the rooms' own data to the message types of ``comms/messages.py``. The
topic of every record is looked up from its type in ``record/channels.py``, the one table of
channels, so the mission writes no topic name of its own.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import msgspec

from onboard.comms.messages import (
    PlanPiece,
    PlanPredictionRecord,
    PlanRecord,
    SetpointRecord,
    Status,
    TriggerRecord,
    ViewpointRecord,
    ViewpointsRecord,
)
from onboard.config import Config
from onboard.mission.planner import PlanningJob
from onboard.mission.states import Mission
from onboard.record.channels import CHANNELS
from onboard.tasking import SurveyTask
from onboard.vehicle.camera import TriggerEvent
from onboard.vehicle.protocol import Vector3
from onboard.vehicle.streamer import StreamedSetpoint

_TOPIC_OF: dict[type[msgspec.Struct], str] = {
    spec.message_type: spec.topic for spec in CHANNELS.values()
}
if len(_TOPIC_OF) != len(CHANNELS):  # a type on two channels would need its topic named
    raise RuntimeError("record/channels.py: a message type is on more than one channel")


def topic_of(message: msgspec.Struct) -> str:
    """The channel ``message`` is recorded on; KeyError for a type no channel carries."""
    try:
        return _TOPIC_OF[type(message)]
    except KeyError:
        raise KeyError(
            f"no channel records {type(message).__name__}; see record/channels.py"
        ) from None


def finite3(values: Vector3) -> Vector3 | None:
    return values if all(math.isfinite(v) for v in values) else None


def finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def plan_record(mission_id: str, plan_json: Mapping[str, Any], job: PlanningJob) -> PlanRecord:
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
        prediction=None
        if "prediction" not in plan_json
        else msgspec.convert(plan_json["prediction"], PlanPredictionRecord),
    )


def viewpoints_record(mission_id: str, task: SurveyTask, home: Vector3 | None) -> ViewpointsRecord:
    """The viewpoints about ``home`` (the request's, else the autopilot's, else unknown)."""
    grid = task.grid
    return ViewpointsRecord(
        mission_id=mission_id,
        viewpoints=[
            ViewpointRecord(index=i, position_ned=_vector(p), max_speed=grid.v_blur)
            for i, p in enumerate(grid.viewpoints)
        ],
        altitude_m=grid.altitude_m,
        gsd_m=grid.gsd_m,
        v_blur=grid.v_blur,
        camera=task.camera.name,
        home_lat_deg=home[0] if home else None,
        home_lon_deg=home[1] if home else None,
        home_alt_m=home[2] if home else None,
    )


def _vector(values: Sequence[float]) -> Vector3:
    return (float(values[0]), float(values[1]), float(values[2]))


def setpoint_record(record: StreamedSetpoint) -> SetpointRecord:
    return SetpointRecord(
        t=record.t_traj,
        position_ned=record.position,
        velocity_ned=record.velocity,
        acceleration_ned=record.acceleration,
        send_time=record.sent_utc_s,
        late_s=record.sent_monotonic_s - record.deadline_s,
        send_monotonic_s=record.sent_monotonic_s,
    )


def trigger_record(event: TriggerEvent, planned: Sequence[float]) -> TriggerRecord:
    """One trigger as fired (or missed) at the viewpoint planned at ``planned``."""
    accepted = event.accepted is not False
    return TriggerRecord(
        viewpoint=event.index,
        planned_time=event.t_viewpoint,
        actual_time=event.t_fire_actual,
        send_time=event.fired_utc_s,
        position_ned=finite3(event.position_ned),
        velocity_ned=finite3(event.velocity_ned),
        speed=finite_or_none(event.speed),
        planned_position_ned=_vector(planned),
        backend=event.backend,
        ok=accepted,
        error=None if accepted else event.result,
        fired_by=event.fired_by,
        exposure_time=finite_or_none(event.t_exposure),
        planned_velocity_ned=finite3(event.planned_velocity_ned),
        along_m=finite_or_none(event.along_m),
        across_m=finite_or_none(event.across_m),
        lag_s=finite_or_none(event.lag_s),
    )


def mission_status(
    vehicle_id: str,
    state: str,
    mission: Mission | None,
    now_monotonic: float,
    *,
    last_error: str | None,
    recording: str | None,
    message: str | None,
    time: float,
) -> Status:
    """The status as published: progress and ETA from the survey's start on the monotonic
    clock (``now_monotonic``), ``time`` the wall-clock stamp."""
    progress, eta = 0.0, None
    if mission and mission.plan_record and mission.survey_started_monotonic is not None:
        duration = mission.plan_record.duration_s
        elapsed = now_monotonic - mission.survey_started_monotonic
        progress = min(1.0, max(0.0, elapsed / duration)) if duration > 0 else 1.0
        eta = max(0.0, duration - elapsed)
    return Status(
        vehicle_id=vehicle_id,
        state=state,
        mission_id=mission.mission_id if mission else None,
        progress=progress,
        viewpoint=mission.viewpoint if mission else 0,
        viewpoints=mission.task.grid.n_viewpoints if mission else 0,
        eta_s=eta,
        last_error=last_error,
        recording=recording,
        message=message,
        time=time,
    )


def recording_metadata(config: Config, mission_id: str, raw: bytes) -> dict[str, dict[str, str]]:
    """The request as received and the config flown, for the recording's metadata."""
    return {
        "request": {"json": raw.decode("utf-8", "replace"), "mission_id": mission_id},
        "config": {"json": msgspec.json.encode(config).decode()},
    }
