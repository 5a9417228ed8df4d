"""One recording -> every number of the post-flight report (``FlightAnalysis``).

The trajectory clock is tied to wall time by the setpoints (each records its trajectory
time and its send time), so the plan, the setpoints, the telemetry and the triggers all
land on one axis: seconds since the trajectory started (``t`` in the report).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from onboard.analysis import metrics as mx
from onboard.analysis.load import FlightData, Samples, SetpointSamples, load_flight
from onboard.analysis.metrics import BatteryUse, ErrorStats, FloatArray, LagEstimate, StreamHealth
from onboard.comms.messages import PlanRecord, TriggerRecord, ViewpointsRecord
from onboard.planning.trajectory import PiecewiseThrustTrajectory
from onboard.record.channels import Topic
from onboard.record.reader import Recording
from onboard.vehicle import trigger_geometry as geo

ARRIVAL_RADIUS_M = 2.0
"""The survey counts as flown only if the vehicle came this close to the plan's end point."""
ARRIVAL_SLACK_M = 0.2
FEEDBACK_WINDOW_S = 2.0
MAX_LAG_S = 2.0
"""The longest setpoint-to-vehicle lag looked for (PX4 at survey speed: about 0.8 s)."""
LEGACY_FIRED_BY = "planned_time"
"""Triggers recorded before ``fired_by`` existed were all fired by time."""
END_STATES = ("FINISHING", "ABORTING", "IDLE", "REJECTED")


@dataclass(frozen=True)
class FileReport:
    path: str
    size_bytes: int
    complete: bool
    truncated: bool
    usable_bytes: int | None
    reader_error: str | None
    chunks: int
    messages: int
    topics: dict[str, int]
    first_unix_s: float
    last_unix_s: float
    last_state: str | None
    """The mission state when the recording ends (where a truncated file was cut)."""
    undecodable: dict[str, int]
    schema_problems: int
    schema_problem_examples: list[str]


@dataclass(frozen=True)
class SurveyInfo:
    mission_id: str | None
    name: str | None
    camera: str | None
    viewpoints: int
    altitude_m: float
    gsd_m: float
    v_blur: float
    shutter_s: float
    shutter_source: str
    max_blur_px: float
    plan_method: str | None
    plan_solve_s: float


@dataclass(frozen=True)
class SurveyTimes:
    planned_s: float
    """The plan's duration: trajectory start to rest at the last viewpoint."""
    flown_s: float
    """Trajectory start until the vehicle reached the plan's end point (within
    ARRIVAL_SLACK_M of its closest approach; NaN if it never came within ARRIVAL_RADIUS_M)."""
    end_point_miss_m: float
    """Closest approach to the plan's end point once the last leg had begun."""
    streamed_s: float
    """Trajectory start until the last setpoint (the stream ends when the plan does)."""
    survey_state_s: float
    """Time in the SURVEY state (includes the offboard pre-roll)."""
    mission_s: float
    """First to last state transition: planning, take-off, survey, end action."""
    trajectory_start_unix_s: float


@dataclass(frozen=True)
class Tracking:
    position_vs_setpoint_m: ErrorStats
    velocity_vs_setpoint_m_s: ErrorStats
    position_vs_plan_m: ErrorStats
    velocity_vs_plan_m_s: ErrorStats
    lag: LagEstimate
    """Setpoint to vehicle, from /setpoint and the telemetry of this flight."""


@dataclass(frozen=True)
class ViewpointReport:
    index: int
    position_ned: tuple[float, float, float]
    planned_time_s: float
    planned_speed_m_s: float
    triggered: bool
    trigger_ok: bool
    confirmed: bool
    trigger_time_s: float
    """Trajectory time the trigger command went out."""
    trigger_position_ned: tuple[float, float, float] | None
    position_error_m: float
    horizontal_error_m: float
    speed_m_s: float
    v_blur: float
    blur_px: float
    blurred: bool
    yaw_deg: float
    trigger_error: str | None
    fired_by: str | None
    """crossing, closest_approach, planned_time or missed (None: no trigger recorded)."""
    missed: bool
    along_m: float
    """The picture from its viewpoint along the planned velocity there (> 0: past it)."""
    across_m: float
    """... and horizontally across the lane (> 0: right of the direction of travel)."""
    trigger_lag_s: float
    """The lag the trigger used for its window and fallback (measured in flight)."""
    predicted_speed_m_s: float = math.nan
    """The speed the plan's flight prediction expected at this passage (NaN: none)."""
    predicted_distance_m: float = math.nan
    """... and the distance to the viewpoint it expected there."""


@dataclass(frozen=True)
class ViewpointTotals:
    viewpoints: int
    triggered: int
    confirmed: int
    failed: int
    blurred: int
    missing: list[int]
    """Viewpoints without a picture (never triggered, or missed)."""
    missed: list[int]
    """Viewpoints whose trigger was recorded as missed (it could not fire there)."""
    fired_by: dict[str, int]
    max_along_m: float
    """Largest |along-lane| distance of a picture to its viewpoint."""
    max_across_m: float
    """Largest |across-lane| distance of a picture to its viewpoint."""
    max_position_error_m: float
    max_speed_m_s: float
    max_blur_px: float
    extra_triggers: int
    """Triggers naming no viewpoint of the survey, or repeats."""


@dataclass(frozen=True)
class Incidents:
    aborts: list[str]
    rejections: list[str]
    failsafes: list[str]
    warnings: list[str]
    flight_modes: list[tuple[float, str]]
    """Each flight-mode change: (t, mode)."""


@dataclass
class FlightAnalysis:
    """The report's numbers (``report.json`` is this, serialised)."""

    file: FileReport
    survey: SurveyInfo | None
    no_survey_reason: str | None
    times: SurveyTimes | None
    tracking: Tracking | None
    viewpoints: list[ViewpointReport]
    viewpoint_totals: ViewpointTotals | None
    setpoint_stream: StreamHealth | None
    states: list[tuple[float, str, str, str]]
    """(t, from, to, reason); t since the trajectory start (or the first record)."""
    time_in_state_s: dict[str, float]
    incidents: Incidents
    battery: BatteryUse
    notes: list[str] = field(default_factory=list)

    @property
    def has_survey(self) -> bool:
        return self.survey is not None


@dataclass(frozen=True)
class Series:
    """The time series behind the plots (not serialised); ``t`` since trajectory start."""

    t_telemetry: FloatArray
    position: FloatArray
    velocity: FloatArray
    t_setpoint: FloatArray
    setpoint_position: FloatArray
    setpoint_velocity: FloatArray
    setpoint_intervals_s: FloatArray
    t_error: FloatArray
    position_error_m: FloatArray
    velocity_error_m_s: FloatArray
    plan_position_error_m: FloatArray
    plan_velocity_error_m_s: FloatArray
    t_plan: FloatArray
    plan_position: FloatArray
    plan_velocity: FloatArray


def _nan_stats() -> ErrorStats:
    return ErrorStats(0, math.nan, math.nan, math.nan, math.nan)


def _vec(value: tuple[float, float, float] | None) -> FloatArray:
    if value is None:
        return np.full(3, np.nan)
    return np.array([math.nan if v is None else float(v) for v in value])


def _origin(data: FlightData) -> float:
    duration = data.plan.duration_s if data.plan is not None else math.inf
    origin = mx.trajectory_origin(data.setpoints.t_traj, data.setpoints.send_time, duration)
    if math.isfinite(origin):
        return origin
    starts = [s.time for s in data.states if s.to_state == "SURVEY"]
    if starts and data.config is not None:
        return starts[0] + data.config.vehicle.offboard_preroll_s
    return data.first_time


def _file_report(data: FlightData, schema_problems: list[str]) -> FileReport:
    recording = data.recording
    last = data.last_time
    last_state = None
    for state in data.states:
        if state.time <= last + 1e-6:
            last_state = state.to_state
    return FileReport(
        path=str(recording.path) if recording.path else "",
        size_bytes=data.size_bytes,
        complete=recording.complete,
        truncated=not recording.complete,
        usable_bytes=data.usable_bytes,
        reader_error=recording.error,
        chunks=recording.chunks,
        messages=len(recording.messages),
        topics=recording.topics(),
        first_unix_s=data.first_time,
        last_unix_s=last,
        last_state=last_state,
        undecodable=dict(data.undecodable),
        schema_problems=len(schema_problems),
        schema_problem_examples=schema_problems[:5],
    )


def _survey_info(data: FlightData, notes: list[str]) -> SurveyInfo | None:
    vp = data.viewpoints
    if vp is None and data.plan is None:
        return None
    request = data.request
    config = data.config
    gsd = vp.gsd_m if vp is not None and vp.gsd_m is not None else math.nan
    v_blur = math.nan
    if vp is not None and vp.v_blur is not None:
        v_blur = vp.v_blur
    elif data.plan is not None and data.plan.v_blur is not None:
        v_blur = data.plan.v_blur
    max_blur = math.nan
    if request is not None and request.max_blur_px is not None:
        max_blur = request.max_blur_px
    elif config is not None:
        max_blur = config.survey.max_blur_px
    shutter, source = math.nan, "unknown"
    if request is not None and request.shutter_s is not None:
        shutter, source = request.shutter_s, "request"
    elif data.camera is not None and data.camera.shutter_s is not None:
        shutter, source = data.camera.shutter_s, f"camera {data.camera.name}"
    elif all(math.isfinite(x) and x > 0 for x in (v_blur, gsd, max_blur)):
        shutter, source = mx.shutter_from_v_blur(v_blur, gsd, max_blur), "from v_blur"
    if not math.isfinite(shutter):
        notes.append("exposure time unknown: blur in pixels not computed")
    plan = data.plan
    return SurveyInfo(
        mission_id=(vp.mission_id if vp is not None else None)
        or (plan.mission_id if plan else None),
        name=request.name if request is not None else None,
        camera=vp.camera if vp is not None else None,
        viewpoints=len(vp.viewpoints)
        if vp is not None
        else len(plan.waypoint_piece_index)
        if plan
        else 0,
        altitude_m=vp.altitude_m if vp is not None and vp.altitude_m is not None else math.nan,
        gsd_m=gsd,
        v_blur=v_blur,
        shutter_s=shutter,
        shutter_source=source,
        max_blur_px=max_blur,
        plan_method=plan.method if plan is not None else None,
        plan_solve_s=plan.solve_time_s
        if plan is not None and plan.solve_time_s is not None
        else math.nan,
    )


def _streamed_window(data: FlightData, origin: float) -> NDArray[np.bool_]:
    """The telemetry samples taken while the trajectory was streamed, from its start to
    the last setpoint (the stream ends at the plan's end, or where it was stopped):
    where tracking is judged."""
    sp = data.setpoints
    tel_t = data.telemetry_position.t
    tracking = sp.t_traj > 0.0
    end = float(sp.send_time[tracking].max()) if np.any(tracking) else math.nan
    if not math.isfinite(end):
        return np.zeros(tel_t.size, bool)
    return np.asarray((tel_t >= origin) & (tel_t <= end))


def _errors_vs_plan(
    traj: PiecewiseThrustTrajectory | None, t_traj: FloatArray, pos: FloatArray, vel: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Position and velocity error against the plan at trajectory times ``t_traj``."""
    if traj is None or not t_traj.size:
        return np.full(t_traj.size, np.nan), np.full(t_traj.size, np.nan)
    planned = traj.sample(t_traj)
    return (
        np.linalg.norm(pos - planned.position, axis=1),
        np.linalg.norm(vel - planned.velocity, axis=1),
    )


def _plan_samples(
    traj: PiecewiseThrustTrajectory | None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The plan at 50 Hz: (t, position, velocity); empty without a plan."""
    if traj is None:
        return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
    t_plan = np.linspace(0.0, traj.duration, max(2, int(traj.duration * 50) + 1))
    sample = traj.sample(t_plan)
    return t_plan, sample.position, sample.velocity


def _series(data: FlightData, origin: float) -> Series:
    sp = data.setpoints
    tel_t = data.telemetry_position.t
    pos = data.telemetry_position.values
    vel = data.telemetry_velocity.values
    window = _streamed_window(data, origin)
    t_win = tel_t[window]
    sp_pos = mx.zero_order_hold(t_win, sp.send_time, sp.position)
    sp_vel = mx.zero_order_hold(t_win, sp.send_time, sp.velocity)
    e_plan, e_plan_vel = _errors_vs_plan(data.trajectory, t_win - origin, pos[window], vel[window])
    t_plan, plan_pos, plan_vel = _plan_samples(data.trajectory)
    sends = _send_clock(sp)
    send = np.sort(sends[np.isfinite(sends)])
    return Series(
        t_telemetry=tel_t - origin,
        position=pos,
        velocity=vel,
        t_setpoint=sp.send_time - origin,
        setpoint_position=sp.position,
        setpoint_velocity=sp.velocity,
        setpoint_intervals_s=np.diff(send),
        t_error=t_win - origin,
        position_error_m=np.linalg.norm(pos[window] - sp_pos, axis=1),
        velocity_error_m_s=np.linalg.norm(vel[window] - sp_vel, axis=1),
        plan_position_error_m=e_plan,
        plan_velocity_error_m_s=e_plan_vel,
        t_plan=t_plan,
        plan_position=plan_pos,
        plan_velocity=plan_vel,
    )


@dataclass(frozen=True)
class _Planned:
    """What the survey and the plan say of one viewpoint, before any picture."""

    position: FloatArray
    time_s: float | None
    """Planned passage time; None where the plan lists fewer viewpoints than the survey."""
    speed_m_s: float
    v_blur: float
    frame: geo.LaneFrame | None


def _planned_viewpoints(data: FlightData, survey: SurveyInfo) -> list[_Planned]:
    vp = data.viewpoints
    traj = data.trajectory
    if vp is not None:
        positions = [_vec(v.position_ned) for v in vp.viewpoints]
    elif traj is not None:
        positions = list(traj.waypoint_positions)
    else:
        positions = []
    n = len(positions)
    times = traj.waypoint_times if traj is not None else np.full(n, np.nan)
    speeds = (
        np.linalg.norm(traj.waypoint_velocities, axis=1) if traj is not None else np.full(n, np.nan)
    )
    frames = _lane_frames(traj, positions)
    return [
        _Planned(
            position=np.asarray(position, dtype=float),
            time_s=float(times[i]) if i < len(times) else None,
            speed_m_s=float(speeds[i]) if i < len(speeds) else math.nan,
            v_blur=_v_blur(data.viewpoints, i, survey.v_blur),
            frame=frames[i] if i < len(frames) else None,
        )
        for i, position in enumerate(positions)
    ]


def _v_blur(vp: ViewpointsRecord | None, i: int, survey_v_blur: float) -> float:
    """The viewpoint's own speed limit where the survey set one, else the survey's."""
    if vp is not None and i < len(vp.viewpoints):
        max_speed = vp.viewpoints[i].max_speed
        if max_speed is not None:
            return float(max_speed)
    return survey_v_blur


def _triggers_by_viewpoint(triggers: list[TriggerRecord]) -> dict[int, list[int]]:
    """Viewpoint -> the indices of its triggers, in recorded order."""
    by_index: dict[int, list[int]] = {}
    for k, trig in enumerate(triggers):
        by_index.setdefault(trig.viewpoint, []).append(k)
    return by_index


def _extra_triggers(by_index: dict[int, list[int]], n: int) -> int:
    """Repeats, and triggers naming no viewpoint of the survey."""
    extra = sum(max(0, len(ks) - 1) for i, ks in by_index.items() if 0 <= i < n)
    return extra + sum(len(ks) for i, ks in by_index.items() if not 0 <= i < n)


def _confirmed_viewpoints(data: FlightData, by_index: dict[int, list[int]], n: int) -> set[int]:
    """Viewpoints whose picture the autopilot confirmed: CAMERA_TRIGGER matched to a
    trigger by the daemon, or else by arrival order and time."""
    first_triggers = [
        (i, data.triggers[ks[0]])
        for i, ks in sorted(by_index.items())
        if 0 <= i < n and not _is_missed(data.triggers[ks[0]])
    ]
    confirmed = {f.viewpoint for f in data.feedback if f.viewpoint is not None}
    loose = [f for f in data.feedback if f.viewpoint is None]
    if loose:
        pending = [(i, t) for i, t in first_triggers if i not in confirmed]
        matches = mx.match_feedback(
            [t.send_time for _, t in pending], [f.time for f in loose], FEEDBACK_WINDOW_S
        )
        confirmed |= {i for (i, _), m in zip(pending, matches, strict=True) if m is not None}
    return confirmed


def _unfired_report(index: int, planned: _Planned) -> ViewpointReport:
    """A viewpoint no trigger was recorded for."""
    return ViewpointReport(
        index=index,
        position_ned=_tuple3(planned.position),
        planned_time_s=planned.time_s if planned.time_s is not None else math.nan,
        planned_speed_m_s=planned.speed_m_s,
        triggered=False,
        trigger_ok=False,
        confirmed=False,
        trigger_time_s=math.nan,
        trigger_position_ned=None,
        position_error_m=math.nan,
        horizontal_error_m=math.nan,
        speed_m_s=math.nan,
        v_blur=planned.v_blur,
        blur_px=math.nan,
        blurred=False,
        yaw_deg=math.nan,
        trigger_error=None,
        fired_by=None,
        missed=False,
        along_m=math.nan,
        across_m=math.nan,
        trigger_lag_s=math.nan,
    )


def _picture_speed(trig: TriggerRecord) -> float:
    """The speed at the trigger as recorded, else from its velocity (NaN if neither)."""
    speed = trig.speed
    if speed is None:
        speed = float(np.linalg.norm(_vec(trig.velocity_ned)))
    return speed if math.isfinite(speed) else math.nan


def _blur(speed_m_s: float, survey: SurveyInfo) -> float:
    """Motion blur in pixels; NaN where the exposure or the GSD is unknown."""
    if not (math.isfinite(survey.shutter_s) and math.isfinite(survey.gsd_m) and survey.gsd_m > 0):
        return math.nan
    return float(mx.blur_px(speed_m_s, survey.shutter_s, survey.gsd_m))


def _yaw_at(yaw_deg: Samples, t_unix: float) -> float:
    if not len(yaw_deg):
        return math.nan
    return float(mx.interpolate([t_unix], yaw_deg.t, yaw_deg.values)[0, 0])


def _fired_report(
    index: int,
    planned: _Planned,
    trig: TriggerRecord,
    *,
    survey: SurveyInfo,
    origin: float,
    confirmed: bool,
    yaw_deg: Samples,
) -> ViewpointReport:
    """A viewpoint's first trigger: where the picture was taken, how fast, how blurred.
    A missed trigger keeps only its reason (no distance, speed or blur: no picture)."""
    missed = _is_missed(trig)
    measured = _vec(trig.position_ned)
    error = measured - planned.position
    speed = _picture_speed(trig)
    blur = _blur(speed, survey)
    along, across = _offsets(trig, measured, planned.frame)
    if missed:
        along = across = speed = blur = math.nan
        error = np.full(3, np.nan)
    return ViewpointReport(
        index=index,
        position_ned=_tuple3(planned.position),
        planned_time_s=planned.time_s if planned.time_s is not None else trig.planned_time,
        planned_speed_m_s=planned.speed_m_s,
        triggered=not missed,
        trigger_ok=trig.ok and not missed,
        confirmed=confirmed,
        trigger_time_s=trig.send_time - origin,
        trigger_position_ned=None if trig.position_ned is None or missed else _tuple3(measured),
        position_error_m=float(np.linalg.norm(error)),
        horizontal_error_m=float(np.hypot(error[0], error[1])),
        speed_m_s=float(speed),
        v_blur=planned.v_blur,
        blur_px=blur,
        blurred=bool(math.isfinite(blur) and blur > survey.max_blur_px),
        yaw_deg=_yaw_at(yaw_deg, trig.send_time),
        trigger_error=trig.error,
        fired_by=trig.fired_by or LEGACY_FIRED_BY,
        missed=missed,
        along_m=float(along),
        across_m=float(across),
        trigger_lag_s=_float(trig.lag_s),
    )


def _worst(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return max(finite) if finite else math.nan


def _totals(reports: list[ViewpointReport], extra_triggers: int) -> ViewpointTotals:
    return ViewpointTotals(
        viewpoints=len(reports),
        triggered=sum(r.triggered for r in reports),
        confirmed=sum(r.confirmed for r in reports),
        failed=sum(r.triggered and not r.trigger_ok for r in reports),
        blurred=sum(r.blurred for r in reports),
        missing=[r.index for r in reports if not r.triggered],
        missed=[r.index for r in reports if r.missed],
        fired_by={
            name: sum(r.fired_by == name for r in reports)
            for name in ("crossing", "closest_approach", "planned_time", "missed")
        },
        max_along_m=_worst([abs(r.along_m) for r in reports]),
        max_across_m=_worst([abs(r.across_m) for r in reports]),
        max_position_error_m=_worst([r.position_error_m for r in reports]),
        max_speed_m_s=_worst([r.speed_m_s for r in reports]),
        max_blur_px=_worst([r.blur_px for r in reports]),
        extra_triggers=extra_triggers,
    )


def _viewpoints(
    data: FlightData, survey: SurveyInfo, origin: float
) -> tuple[list[ViewpointReport], ViewpointTotals]:
    """Each viewpoint with its first trigger (or none), and the totals over them all."""
    planned = _planned_viewpoints(data, survey)
    n = len(planned)
    by_index = _triggers_by_viewpoint(data.triggers)
    confirmed = _confirmed_viewpoints(data, by_index, n)
    reports: list[ViewpointReport] = []
    for i, viewpoint in enumerate(planned):
        ks = by_index.get(i)
        if not ks:
            reports.append(_unfired_report(i, viewpoint))
            continue
        reports.append(
            _fired_report(
                i,
                viewpoint,
                data.triggers[ks[0]],
                survey=survey,
                origin=origin,
                confirmed=i in confirmed,
                yaw_deg=data.yaw_deg,
            )
        )
    reports = _with_prediction(reports, data.plan)
    return reports, _totals(reports, _extra_triggers(by_index, n))


def _with_prediction(
    reports: list[ViewpointReport], plan: PlanRecord | None
) -> list[ViewpointReport]:
    """Each picture beside what the plan's flight prediction said of it."""
    prediction = plan.prediction if plan is not None else None
    if prediction is None or len(prediction.viewpoints) != len(reports):
        return reports
    return [
        dataclasses.replace(r, predicted_speed_m_s=p.speed_m_s, predicted_distance_m=p.distance_m)
        for r, p in zip(reports, prediction.viewpoints, strict=True)
    ]


def _is_missed(trig: TriggerRecord) -> bool:
    return trig.fired_by == "missed"


def _float(value: float | None) -> float:
    return math.nan if value is None else float(value)


def _tuple3(vector: FloatArray) -> tuple[float, float, float]:
    return (float(vector[0]), float(vector[1]), float(vector[2]))


def _lane_frames(
    traj: PiecewiseThrustTrajectory | None, positions: list[FloatArray]
) -> list[geo.LaneFrame | None]:
    """Each viewpoint's lane frame as the daemon's trigger builds it (for recordings made
    before the trigger recorded its along/across distances itself)."""
    from onboard.vehicle.camera import planned_viewpoints

    if traj is None or not positions:
        return [None] * len(positions)
    try:
        planned = planned_viewpoints(
            traj, traj.waypoint_times.tolist(), [tuple(map(float, p)) for p in positions]
        )
    except ValueError:
        return [None] * len(positions)
    return [vp.frame for vp in planned]


def _offsets(
    trig: TriggerRecord, measured: FloatArray, frame: geo.LaneFrame | None
) -> tuple[float, float]:
    if trig.along_m is not None and trig.across_m is not None:
        return float(trig.along_m), float(trig.across_m)
    if frame is None or not np.all(np.isfinite(measured)):
        return math.nan, math.nan
    return geo.lane_offsets(frame, tuple(map(float, measured)))


def _lag(data: FlightData, origin: float) -> LagEstimate:
    """Setpoint to vehicle over the tracked part of the flight (trajectory t > 0)."""
    sp = data.setpoints
    tracking = sp.t_traj > 0.0
    if not np.any(tracking):
        return LagEstimate(math.nan, math.nan, math.nan, 0)
    start = float(sp.send_time[tracking].min())
    end = float(sp.send_time[tracking].max())
    t = data.telemetry_position.t
    window = (t >= start) & (t <= end)
    return mx.best_lag(
        t[window],
        data.telemetry_position.values[window],
        sp.send_time[tracking],
        sp.position[tracking],
        max_lag_s=MAX_LAG_S,
    )


def _incidents(data: FlightData, origin: float) -> Incidents:
    """Aborts, rejections, failsafes and warnings, with t since the trajectory start.

    Leaving OFFBOARD during SURVEY is a failsafe (or a pilot take-over) only while the
    trajectory was still being flown: once the stream has reached the plan's end, the
    streamer itself commands HOLD."""
    aborts = [
        f"t={s.time - origin:.1f} s: {s.reason}" for s in data.states if s.to_state == "ABORTING"
    ]
    rejections = [s.reason for s in data.states if s.to_state == "REJECTED"]
    modes: list[tuple[float, str]] = []
    for record in data.modes:
        if not modes or modes[-1][1] != record.flight_mode:
            modes.append((record.time - origin, record.flight_mode))
    failsafes: list[str] = []

    def state_at(t_unix: float) -> str | None:
        state = None
        for s in data.states:
            if s.time <= t_unix:
                state = s.to_state
        return state

    tracking = data.setpoints.t_traj > 0.0
    completed_at = math.inf
    if data.plan is not None and np.any(tracking):
        done = tracking & (data.setpoints.t_traj >= data.plan.duration_s - 1e-6)
        if np.any(done):
            completed_at = float(data.setpoints.send_time[done].min()) - origin
    previous: str | None = None
    for t, mode in modes:
        daemon_state = state_at(t + origin)
        if (
            previous == "OFFBOARD"
            and mode != "OFFBOARD"
            and daemon_state == "SURVEY"
            and t < completed_at
        ):
            failsafes.append(f"t={t:.1f} s: left OFFBOARD for {mode} during the survey")
        elif mode in ("RETURN_TO_LAUNCH", "LAND") and daemon_state not in END_STATES:
            failsafes.append(f"t={t:.1f} s: {mode} while the daemon was {daemon_state}")
        previous = mode
    warnings = [
        f"t={e.time - origin:.1f} s: {e.message}"
        for e in data.events
        if e.kind in ("warning", "error")
    ]
    warnings += [f"t={t - origin:.1f} s: PX4: {text}" for t, _level, text in data.log_warnings]
    for t, _level, text in data.log_warnings:
        if "failsafe" in text.lower():
            failsafes.append(f"t={t - origin:.1f} s: PX4 says: {text}")
    return Incidents(
        aborts=aborts,
        rejections=rejections,
        failsafes=failsafes,
        warnings=warnings,
        flight_modes=modes,
    )


def _no_survey_reason(file: FileReport) -> str:
    topics = ", ".join(f"{k} ({v})" for k, v in sorted(file.topics.items())) or "none"
    reason = (
        f"no survey in this recording: no {Topic.VIEWPOINTS} or {Topic.PLAN} message "
        f"(topics: {topics})"
    )
    if not file.complete:
        reason += f"; the file is truncated ({file.reader_error})"
    return reason


def _tracking(series: Series, data: FlightData, origin: float) -> Tracking:
    return Tracking(
        position_vs_setpoint_m=mx.error_stats(series.position_error_m, series.t_error),
        velocity_vs_setpoint_m_s=mx.error_stats(series.velocity_error_m_s, series.t_error),
        position_vs_plan_m=mx.error_stats(series.plan_position_error_m, series.t_error),
        velocity_vs_plan_m_s=mx.error_stats(series.plan_velocity_error_m_s, series.t_error),
        lag=_lag(data, origin),
    )


def _arrival(data: FlightData, origin: float) -> tuple[float, float]:
    """(flown time, end-point miss): arrival at the end point, looked for once the last
    leg has begun, is the first time the vehicle is within ARRIVAL_SLACK_M of its closest
    approach (PX4 lags, and an end action may start before it settles, so "exactly there"
    may never happen). NaN where it never came within ARRIVAL_RADIUS_M."""
    traj = data.trajectory
    if traj is None or not len(data.telemetry_position):
        return math.nan, math.nan
    wt = traj.waypoint_times
    after = origin + (float(wt[-2]) if wt.size >= 2 else 0.0)
    t_pos = data.telemetry_position.t
    late = t_pos >= after
    if not np.any(late):
        return math.nan, math.nan
    target = traj.sample(traj.duration).position
    distance = np.linalg.norm(data.telemetry_position.values[late] - target, axis=1)
    miss = float(np.nanmin(distance)) if np.any(np.isfinite(distance)) else math.nan
    if not (math.isfinite(miss) and miss <= ARRIVAL_RADIUS_M):
        return math.nan, miss
    first = int(np.flatnonzero(distance <= miss + ARRIVAL_SLACK_M)[0])
    return float(t_pos[late][first] - origin), miss


def _survey_times(data: FlightData, origin: float, time_in_state: dict[str, float]) -> SurveyTimes:
    traj = data.trajectory
    planned = (
        traj.duration if traj is not None else (data.plan.duration_s if data.plan else math.nan)
    )
    flown, miss = _arrival(data, origin)
    tracking_sends = data.setpoints.send_time[data.setpoints.t_traj > 0.0]
    streamed = float(tracking_sends.max() - origin) if tracking_sends.size else math.nan
    mission = (data.states[-1].time - data.states[0].time) if data.states else math.nan
    return SurveyTimes(
        planned_s=planned,
        flown_s=flown,
        end_point_miss_m=miss,
        streamed_s=streamed,
        survey_state_s=time_in_state.get("SURVEY", math.nan),
        mission_s=mission,
        trajectory_start_unix_s=origin,
    )


def _schema_problems(data: FlightData, validate: bool) -> list[str]:
    from onboard.record.reader import validate_recording

    if not validate:
        return []
    return [f"{p.topic}[{p.index}]: {p.message}" for p in validate_recording(data.recording)]


def _without_survey(data: FlightData, file: FileReport, origin: float) -> FlightAnalysis:
    """What every recording has: the file, the states, the incidents, the battery."""
    return FlightAnalysis(
        file=file,
        survey=None,
        no_survey_reason=_no_survey_reason(file),
        times=None,
        tracking=None,
        viewpoints=[],
        viewpoint_totals=None,
        setpoint_stream=None,
        states=[(s.time - origin, s.from_state, s.to_state, s.reason) for s in data.states],
        time_in_state_s=mx.state_durations(
            [(s.time, s.from_state, s.to_state) for s in data.states], data.last_time
        ),
        incidents=_incidents(data, origin),
        battery=mx.battery_use(data.battery.values[:, 0], data.battery.values[:, 1]),
    )


def _send_clock(setpoints: SetpointSamples) -> FloatArray:
    """The send times the stream's intervals are judged by: the daemon's monotonic clock where
    every setpoint carries it, since a wall-clock step during the flight (NTP or GPS time
    setting the companion computer's clock) would otherwise read as a gap or a burst;
    ``send_time`` (UNIX s) in recordings from before the field."""
    monotonic = setpoints.send_monotonic_s
    if monotonic.size and bool(np.all(np.isfinite(monotonic))):
        return monotonic
    return setpoints.send_time


def analyze_flight(
    data: FlightData, *, validate: bool = True
) -> tuple[FlightAnalysis, Series | None]:
    """Every number of the report, and the series behind the plots (None without a survey)."""
    notes = list(data.notes)
    file = _file_report(data, _schema_problems(data, validate))
    survey = _survey_info(data, notes)
    origin = _origin(data)
    common = _without_survey(data, file, origin)
    if survey is None:
        return dataclasses.replace(common, notes=notes), None
    series = _series(data, origin)
    tracking = _tracking(series, data, origin)
    if series.t_error.size == 0:
        notes.append("no telemetry while the trajectory was streamed: tracking not computed")
    times = _survey_times(data, origin, common.time_in_state_s)
    viewpoints, totals = _viewpoints(data, survey, origin)
    stream = None
    if len(data.setpoints):
        stream = mx.stream_health(_send_clock(data.setpoints), data.setpoints.late_s)
    if not file.complete:
        notes.append(
            f"truncated recording: analysis covers the first {file.usable_bytes} of "
            f"{file.size_bytes} bytes, up to state {file.last_state}"
        )
    analysis = dataclasses.replace(
        common,
        survey=survey,
        no_survey_reason=None,
        times=times,
        tracking=tracking,
        viewpoints=viewpoints,
        viewpoint_totals=totals,
        setpoint_stream=stream,
        notes=notes,
    )
    return analysis, series


def analyze_recording(
    source: str | Path | Recording, *, validate: bool = True
) -> tuple[FlightAnalysis, Series | None, FlightData]:
    """Read and analyse one recording (a path or one already read)."""
    data = load_flight(source)
    analysis, series = analyze_flight(data, validate=validate)
    return analysis, series, data
