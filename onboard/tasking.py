"""A decoded survey request -> the survey grid and the limits to plan it with.

Pure glue between the contract (``comms.messages.SurveyRequest``), the configuration and
the survey room; the daemon and ``onboard grid`` both call it so a request means the same
thing on the ground and in the air. Every input is checked before anything is computed,
and every refusal is a ``SurveyError`` naming the request field.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import msgspec
import numpy as np

from onboard.comms.messages import CameraSpec, SurveyRequest
from onboard.config import Config, G
from onboard.survey.camera import Camera, check_blur, check_shutter
from onboard.survey.coverage import (
    MAX_COORDINATE_M,
    SurveyGrid,
    area_polygon,
    check_overlap,
    normalize_sweep_angle,
    survey_grid,
)
from onboard.survey.errors import GeofenceError, SurveyError
from onboard.survey.geo import Home, check_home, latlon_ring_to_ne, ne_to_latlon

_AT = "- at `$"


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


def decode_request(data: bytes | str) -> SurveyRequest:
    """JSON -> SurveyRequest; a malformed request is a ``SurveyError`` naming its field."""
    try:
        return msgspec.json.decode(data, type=SurveyRequest)
    except msgspec.ValidationError as error:
        text = str(error)
        message, _, path = text.partition(" " + _AT)
        path = path.rstrip("`").lstrip(".")
        unknown = message.startswith("Object contains unknown field `")
        if unknown:
            key = message.split("`")[1]
            path = ".".join(p for p in (path, key) if p)
            message = "unknown field"
        raise SurveyError(path or "request", message) from None
    except msgspec.DecodeError as error:
        raise SurveyError("request", f"not valid JSON ({error})") from None


def _finite(value: float | None, field: str) -> float | None:
    if value is not None and not math.isfinite(value):
        raise SurveyError(field, f"must be a finite number, got {value!r}")
    return value


def resolve_camera(
    camera: str | CameraSpec | None, config: Config, cameras: Mapping[str, Camera]
) -> Camera:
    """A library name, a full spec, or (None) the configured default camera."""
    if isinstance(camera, CameraSpec):
        return Camera(
            name=camera.name,
            image_width_px=camera.image_width_px,
            image_height_px=camera.image_height_px,
            sensor_width_mm=camera.sensor_width_mm,
            sensor_height_mm=camera.sensor_height_mm,
            focal_length_mm=camera.focal_length_mm,
            hfov_deg=camera.hfov_deg,
            vfov_deg=camera.vfov_deg,
            shutter_s=camera.shutter_s,
        )
    name = config.survey.camera if camera is None else camera
    if name not in cameras:
        known = ", ".join(sorted(cameras)) or "none"
        source = "survey.camera in the config" if camera is None else "the camera library"
        raise SurveyError("camera", f"unknown camera {name!r} (not in {source}; known: {known})")
    return cameras[name]


def _altitude(request: SurveyRequest, config: Config, camera: Camera) -> float:
    fence = config.geofence
    if request.gsd_m is not None and request.altitude_m is not None:
        raise SurveyError("gsd_m", "give gsd_m or altitude_m, not both")
    if request.gsd_m is None and request.altitude_m is None:
        raise SurveyError("gsd_m", "give gsd_m (m/px) or altitude_m (m above take-off)")
    if request.altitude_m is not None:
        altitude = _finite(request.altitude_m, "altitude_m")
        assert altitude is not None
        if not fence.min_altitude_m <= altitude <= fence.max_altitude_m:
            raise GeofenceError(
                "altitude_m",
                f"{altitude:g} m is outside the geofence [{fence.min_altitude_m:g}, "
                f"{fence.max_altitude_m:g}] m (geofence.min_altitude_m/max_altitude_m)",
            )
        return altitude
    gsd = _finite(request.gsd_m, "gsd_m")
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
    u_max, v_max = config.limits.u_max, config.limits.v_max
    if request.limits is None:
        return u_max, v_max
    u = _finite(request.limits.u_max, "limits.u_max")
    v = _finite(request.limits.v_max, "limits.v_max")
    if u is not None:
        if u <= G:
            raise SurveyError("limits.u_max", f"must be > {G} N/kg (the vehicle could not hover)")
        if u > u_max:
            raise SurveyError(
                "limits.u_max", f"{u:g} N/kg is above the configured {u_max:g} (limits.u_max)"
            )
        u_max = u
    if v is not None:
        if v <= 0.0:
            raise SurveyError("limits.v_max", "must be > 0 m/s")
        if v > v_max:
            raise SurveyError(
                "limits.v_max", f"{v:g} m/s is above the configured {v_max:g} (limits.v_max)"
            )
        v_max = v
    return u_max, v_max


def _area(
    request: SurveyRequest, home_lla: Home | None
) -> tuple[list[tuple[float, float]], list[list[tuple[float, float]]], str, str, Home | None]:
    """The area's rings in NED metres about the vehicle's home, and the field names used."""
    if request.area is not None and request.area_ned is not None:
        raise SurveyError("area", "give area (WGS-84) or area_ned (local metres), not both")
    if request.area is None and request.area_ned is None:
        raise SurveyError("area_ned", "give area ([[lat, lon], ...]) or area_ned ([[n, e], ...])")
    request_home = check_home(request.home) if request.home is not None else None
    vehicle_home = check_home(home_lla, "home_lla") if home_lla is not None else None
    frame_home = vehicle_home or request_home
    if request.area is not None:
        if request.holes_ned is not None:
            raise SurveyError("holes_ned", "a WGS-84 area takes WGS-84 holes (holes)")
        if frame_home is None:
            raise SurveyError(
                "home", "a WGS-84 area needs a home point (request home or vehicle home)"
            )
        outer = latlon_ring_to_ne(request.area, frame_home, "area")
        holes = [
            latlon_ring_to_ne(h, frame_home, f"holes[{i}]")
            for i, h in enumerate(request.holes or ())
        ]
        return outer, holes, "area", "holes", frame_home
    if request.holes is not None:
        raise SurveyError("holes", "a local area (area_ned) takes local holes (holes_ned)")
    outer = [tuple(p) for p in request.area_ned or ()]
    holes = [[tuple(p) for p in h] for h in request.holes_ned or ()]
    if request_home is not None and vehicle_home is not None and request_home != vehicle_home:
        # area_ned was drawn about the request's home: move it into the vehicle's frame.
        def shift(ring: list[tuple[float, float]], field: str) -> list[tuple[float, float]]:
            points = np.asarray(ring, dtype=float)
            if (
                points.ndim != 2
                or points.shape[1] != 2
                or not np.isfinite(points).all()
                or (np.abs(points) > MAX_COORDINATE_M).any()
            ):
                return ring  # area_polygon gives the precise refusal
            return latlon_ring_to_ne(
                ne_to_latlon(points, request_home).tolist(), vehicle_home, field
            )

        outer = shift(outer, "area_ned")
        holes = [shift(h, f"holes_ned[{i}]") for i, h in enumerate(holes)]
    return outer, holes, "area_ned", "holes_ned", frame_home


def task_for_request(
    request: SurveyRequest,
    config: Config,
    cameras: Mapping[str, Camera],
    home_lla: tuple[float, float, float] | None = None,
) -> SurveyTask:
    """Resolve and check a whole request; nothing is returned unless all of it is valid.

    ``home_lla`` is the vehicle's home (the origin of PX4's local NED frame) when known; a
    WGS-84 area is converted about it, else about ``request.home``.
    """
    camera = resolve_camera(request.camera, config, cameras)
    shutter = request.shutter_s if request.shutter_s is not None else camera.shutter_s
    check_shutter(shutter, "shutter_s")
    max_blur = config.survey.max_blur_px if request.max_blur_px is None else request.max_blur_px
    check_blur(max_blur)
    overlap_front = check_overlap(
        config.survey.overlap_front if request.overlap_front is None else request.overlap_front,
        "overlap_front",
    )
    overlap_side = check_overlap(
        config.survey.overlap_side if request.overlap_side is None else request.overlap_side,
        "overlap_side",
    )
    sweep = (
        None if request.sweep_angle_deg is None else normalize_sweep_angle(request.sweep_angle_deg)
    )
    u_max, v_max = _limits(request, config)
    altitude = _altitude(request, config, camera)
    outer, holes, field, holes_field, frame_home = _area(request, home_lla)
    polygon = area_polygon(
        outer, holes, field=field, holes_field=holes_field, max_area_m2=config.survey.max_area_m2
    )

    max_distance = config.geofence.max_distance_m
    width, height = camera.footprint(altitude)
    reach = max_distance + 0.5 * math.hypot(width, height)
    vertices = np.asarray(polygon.exterior.coords)
    far = np.hypot(vertices[:, 0], vertices[:, 1])
    if far.max() > reach:
        i = int(far.argmax())
        raise GeofenceError(
            field,
            f"vertex at ({vertices[i, 0]:.1f}, {vertices[i, 1]:.1f}) m is {far[i]:.0f} m from "
            f"home: no picture within geofence.max_distance_m = {max_distance:g} m can see it",
        )

    grid = survey_grid(
        polygon,
        camera,
        altitude_m=altitude,
        overlap_front=overlap_front,
        overlap_side=overlap_side,
        sweep_angle_deg=sweep,
        shutter_s=shutter,
        max_blur_px=max_blur,
        area_field=field,
    )
    distance = np.hypot(grid.viewpoints[:, 0], grid.viewpoints[:, 1])
    if distance.max() > max_distance:
        i = int(distance.argmax())
        raise GeofenceError(
            field,
            f"viewpoint {i} at ({grid.viewpoints[i, 0]:.1f}, {grid.viewpoints[i, 1]:.1f}) m is "
            f"{distance[i]:.0f} m from home, beyond geofence.max_distance_m = {max_distance:g} m",
        )
    return SurveyTask(
        grid=grid,
        limits=PlanLimits(u_max=u_max, v_max=v_max, v_blur=grid.v_blur),
        camera=camera,
        home=frame_home,
    )


def grid_for_request(
    request: SurveyRequest,
    config: Config,
    cameras: Mapping[str, Camera],
    home_lla: tuple[float, float, float] | None = None,
) -> SurveyGrid:
    """The survey grid for ``request`` (see :func:`task_for_request`, which checks it all)."""
    return task_for_request(request, config, cameras, home_lla).grid
