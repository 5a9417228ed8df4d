"""A checked survey request -> the survey grid and the limits to plan it with.

Pure glue between the contract (``comms.messages.SurveyRequest``), the configuration and
the survey room. The request comes from ``onboard.mission.request``, which checked its
fields (``check_request``) and turns every ``SurveyError`` raised here into the one
``RequestError``; what is checked here needs the configuration, the camera library or the
home point.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TypedDict

import msgspec
import numpy as np
from shapely.geometry import Polygon

from onboard.comms.messages import CameraSpec, SurveyRequest
from onboard.config import Config
from onboard.constants import GRAVITY as G
from onboard.constants import MIN_SPEED_M_S
from onboard.survey.camera import Camera, check_blur, check_shutter
from onboard.survey.coverage import (
    MAX_COORDINATE_M,
    FloatArray,
    SurveyGrid,
    area_polygon,
    check_overlap,
    normalize_sweep_angle,
    survey_grid,
)
from onboard.survey.errors import GeofenceError, SurveyError
from onboard.survey.geo import Home, check_home, latlon_ring_to_ne, ne_to_latlon

Ring = list[tuple[float, float]]


@dataclass(frozen=True)
class PlanLimits:
    """The speed and thrust bounds the planner must use for this mission."""

    u_max: float
    v_max: float
    v_blur: float | None


@dataclass(frozen=True)
class SurveyTask:
    """Everything a request resolves to before planning.

    ``home`` is the WGS-84 point the NED frame of ``grid`` is about (``None`` when the
    request was purely local and no home was known).
    """

    grid: SurveyGrid
    limits: PlanLimits
    camera: Camera
    home: Home | None


def resolve_camera(
    camera: str | CameraSpec | None, config: Config, cameras: Mapping[str, Camera]
) -> Camera:
    """A library name, a full spec, or (None) the configured default camera."""
    if isinstance(camera, CameraSpec):
        return Camera(**msgspec.structs.asdict(camera))
    name = config.survey.camera if camera is None else camera
    if name not in cameras:
        known = ", ".join(sorted(cameras)) or "none"
        source = "survey.camera in the config" if camera is None else "the camera library"
        raise SurveyError("camera", f"unknown camera {name!r} (not in {source}; known: {known})")
    return cameras[name]


def _altitude(request: SurveyRequest, config: Config, camera: Camera) -> float:
    """The flying height, inside the geofence's altitude band; exactly one of altitude_m
    and gsd_m is set (``check_request``)."""
    fence = config.geofence
    if request.altitude_m is not None:
        altitude = request.altitude_m
        if not fence.min_altitude_m <= altitude <= fence.max_altitude_m:
            raise GeofenceError(
                "altitude_m",
                f"{altitude:g} m is outside the geofence [{fence.min_altitude_m:g}, "
                f"{fence.max_altitude_m:g}] m (geofence.min_altitude_m/max_altitude_m)",
            )
        return altitude
    gsd = request.gsd_m
    assert gsd is not None
    altitude = camera.altitude_for_gsd(gsd)
    if altitude > fence.max_altitude_m:
        raise GeofenceError(
            "gsd_m",
            f"{gsd * 100:g} cm/px with {camera.name} needs {altitude:.1f} m altitude, above "
            f"the ceiling of {fence.max_altitude_m:g} m (geofence.max_altitude_m)",
        )
    if altitude < fence.min_altitude_m:
        raise GeofenceError(
            "gsd_m",
            f"{gsd * 100:g} cm/px with {camera.name} needs {altitude:.2f} m altitude, below "
            f"the minimum of {fence.min_altitude_m:g} m (geofence.min_altitude_m)",
        )
    return altitude


def _limits(request: SurveyRequest, config: Config) -> tuple[float, float]:
    """The configured limits, lowered (never raised) by the request's."""
    u_max, v_max = config.limits.u_max, config.limits.v_max
    if request.limits is None:
        return u_max, v_max
    u, v = request.limits.u_max, request.limits.v_max
    if u is not None:
        if u <= G:
            raise SurveyError("limits.u_max", f"must be > {G} N/kg (the vehicle could not hover)")
        if u > u_max:
            raise SurveyError(
                "limits.u_max", f"{u:g} N/kg is above the configured {u_max:g} (limits.u_max)"
            )
        u_max = u
    if v is not None:
        if v < MIN_SPEED_M_S:  # the planner's least speed limit: refused here, not after admission
            raise SurveyError("limits.v_max", f"must be >= {MIN_SPEED_M_S:g} m/s, got {v:g}")
        if v > v_max:
            raise SurveyError(
                "limits.v_max", f"{v:g} m/s is above the configured {v_max:g} (limits.v_max)"
            )
        v_max = v
    return u_max, v_max


def _moved(ring: Ring, request_home: Home, vehicle_home: Home, field: str) -> Ring:
    """A ring drawn about the request's home, in the vehicle's NED frame."""
    points = np.asarray(ring, dtype=float)
    if (np.abs(points) > MAX_COORDINATE_M).any():
        return ring  # area_polygon gives the precise refusal
    return latlon_ring_to_ne(ne_to_latlon(points, request_home).tolist(), vehicle_home, field)


@dataclass(frozen=True)
class _Area:
    """The area's rings in NED metres about ``home``, and the request fields they came from."""

    outer: Ring
    holes: list[Ring]
    field: str
    holes_field: str
    home: Home | None


def _area(request: SurveyRequest, home_lla: Home | None) -> _Area:
    """Exactly one of area and area_ned is set, with holes of its kind (``check_request``)."""
    request_home = check_home(request.home) if request.home is not None else None
    vehicle_home = check_home(home_lla, "home_lla") if home_lla is not None else None
    frame_home = vehicle_home or request_home
    if request.area is not None:
        if frame_home is None:
            raise SurveyError(
                "home", "a WGS-84 area needs a home point (request home or vehicle home)"
            )
        outer = latlon_ring_to_ne(request.area, frame_home, "area")
        holes = [
            latlon_ring_to_ne(h, frame_home, f"holes[{i}]")
            for i, h in enumerate(request.holes or ())
        ]
        return _Area(outer, holes, "area", "holes", frame_home)
    outer = list(request.area_ned or ())
    holes = [list(h) for h in request.holes_ned or ()]
    if request_home is not None and vehicle_home is not None and request_home != vehicle_home:
        # area_ned was drawn about the request's home: move it into the vehicle's frame.
        outer = _moved(outer, request_home, vehicle_home, "area_ned")
        holes = [
            _moved(h, request_home, vehicle_home, f"holes_ned[{i}]") for i, h in enumerate(holes)
        ]
    return _Area(outer, holes, "area_ned", "holes_ned", frame_home)


def _farthest(points: FloatArray) -> tuple[int, float]:
    """The point farthest from home (horizontally) and its distance, m."""
    distance = np.hypot(points[:, 0], points[:, 1])
    i = int(distance.argmax())
    return i, float(distance[i])


def _check_reach(
    polygon: Polygon, camera: Camera, altitude: float, field: str, fence: float
) -> None:
    """Every vertex must be seen by some picture taken inside the geofence."""
    width, height = camera.footprint(altitude)
    vertices = np.asarray(polygon.exterior.coords)
    i, far = _farthest(vertices)
    if far > fence + 0.5 * math.hypot(width, height):
        raise GeofenceError(
            field,
            f"vertex at ({vertices[i, 0]:.1f}, {vertices[i, 1]:.1f}) m is {far:.0f} m from "
            f"home: no picture within geofence.max_distance_m = {fence:g} m can see it",
        )


def _swap_hint(request: SurveyRequest, area: _Area, fence: float) -> str:
    """What to add to an out-of-reach WGS-84 area whose vertices, read the other way round
    ([lon, lat]), lie within the fence: the commonest mistake with GeoJSON's order."""
    if request.area is None or area.home is None:
        return ""
    swapped = [(float(lon), float(lat)) for lat, lon in request.area]
    if any(abs(lat) > 90.0 for lat, _ in swapped):
        return ""
    ne = np.asarray(latlon_ring_to_ne(swapped, area.home, "area"))
    if float(np.max(np.hypot(ne[:, 0], ne[:, 1]))) > fence:
        return ""
    return "; latitude and longitude look swapped (read the other way round, it is in reach)"


def _check_viewpoints(grid: SurveyGrid, field: str, fence: float) -> None:
    i, far = _farthest(grid.viewpoints)
    if far > fence:
        n, e = grid.viewpoints[i, 0], grid.viewpoints[i, 1]
        raise GeofenceError(
            field,
            f"viewpoint {i} at ({n:.1f}, {e:.1f}) m is {far:.0f} m from home, beyond "
            f"geofence.max_distance_m = {fence:g} m",
        )


def _check_endurance(grid: SurveyGrid, v_max: float, config: Config, field: str) -> None:
    """A survey no full battery could fly is refused now, not after a minute of planning and
    a preflight refusal: its viewpoints' path at the fastest horizontal speed the per-axis
    limit allows (the diagonal) is a lower bound on any plan's time."""
    battery = config.battery
    usable_s = battery.endurance_s * (1.0 - battery.reserve_percent / 100.0)
    legs_m = np.hypot(*np.diff(grid.viewpoints[:, :2], axis=0).T)
    path_m = float(np.sum(legs_m))
    fastest = math.hypot(v_max, v_max)
    least_s = path_m / fastest
    limit = (
        f"({usable_s:.0f} s: battery.endurance_s less battery.reserve_percent)"
        ": split the area, or fly higher (coarser gsd_m)"
    )
    if least_s > usable_s:
        raise SurveyError(
            field,
            f"needs at least {least_s:.0f} s of flight ({path_m / 1000:.1f} km between "
            f"{grid.n_viewpoints} viewpoints at {fastest:.1f} m/s at most), more than a full "
            f"battery gives {limit}",
        )
    # With planner.speed_cap the lanes are flown at passage_speed_target x v_blur: a tiny
    # max_blur_px (v_blur 0.01 m/s) planned a 29 728 s flight of the demo survey, and its
    # flight prediction ran past the worker's time limit, before any refusal said why.
    lane = np.asarray(grid.lane_index)
    if config.planner.speed_cap and grid.v_blur is not None and lane.size > 1:
        lane_speed = min(config.planner.passage_speed_target * grid.v_blur, fastest)
        lane_m = float(np.sum(legs_m[lane[1:] == lane[:-1]]))
        least_s = lane_m / lane_speed + (path_m - lane_m) / fastest
        if least_s > usable_s:
            raise SurveyError(
                field,
                f"needs at least {least_s:.0f} s of flight: {lane_m / 1000:.2f} km of lanes at "
                f"{lane_speed:.3g} m/s (planner.passage_speed_target x v_blur {grid.v_blur:.3g}"
                f" m/s), more than a full battery gives {limit}, or allow more blur "
                "(max_blur_px) or a shorter shutter",
            )


class _PatternOptions(TypedDict):
    """What of the picture pattern comes from the request or, failing that, the config."""

    overlap_front: float
    overlap_side: float
    shutter_s: float | None
    max_blur_px: float


def _pattern_options(request: SurveyRequest, config: Config, camera: Camera) -> _PatternOptions:
    survey = config.survey
    shutter = request.shutter_s if request.shutter_s is not None else camera.shutter_s
    check_shutter(shutter, "shutter_s")
    max_blur = _or(request.max_blur_px, survey.max_blur_px)
    check_blur(max_blur)
    return _PatternOptions(
        overlap_front=check_overlap(
            _or(request.overlap_front, survey.overlap_front), "overlap_front"
        ),
        overlap_side=check_overlap(_or(request.overlap_side, survey.overlap_side), "overlap_side"),
        shutter_s=shutter,
        max_blur_px=max_blur,
    )


def _or(value: float | None, default: float) -> float:
    return default if value is None else value


def resolve_task(
    request: SurveyRequest,
    config: Config,
    cameras: Mapping[str, Camera],
    home_lla: Home | None = None,
) -> SurveyTask:
    """The task of a request whose fields ``check_request`` passed; ``SurveyError`` (or
    ``GeofenceError``) names the field otherwise. Call ``mission.request.task_for_request``,
    which checks the fields first and gives the one error type.
    """
    camera = resolve_camera(request.camera, config, cameras)
    options = _pattern_options(request, config, camera)
    sweep = (
        None if request.sweep_angle_deg is None else normalize_sweep_angle(request.sweep_angle_deg)
    )
    u_max, v_max = _limits(request, config)
    altitude = _altitude(request, config, camera)
    area = _area(request, home_lla)
    polygon = area_polygon(
        area.outer,
        area.holes,
        field=area.field,
        holes_field=area.holes_field,
        max_area_m2=config.survey.max_area_m2,
    )
    fence = config.geofence.max_distance_m
    try:
        _check_reach(polygon, camera, altitude, area.field, fence)
    except GeofenceError as error:
        raise GeofenceError(error.field, error.message + _swap_hint(request, area, fence)) from None
    grid = survey_grid(
        polygon,
        camera,
        altitude_m=altitude,
        sweep_angle_deg=sweep,
        area_field=area.field,
        **options,
    )
    _check_viewpoints(grid, area.field, fence)
    _check_endurance(grid, v_max, config, area.field)
    return SurveyTask(
        grid=grid,
        limits=PlanLimits(u_max=u_max, v_max=v_max, v_blur=grid.v_blur),
        camera=camera,
        home=area.home,
    )
