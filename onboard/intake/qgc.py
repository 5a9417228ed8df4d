"""QGroundControl ``.plan`` (QGC 4.x) -> a survey request.

The keys are QGC's own, as its source writes them: the plan (``fileType: "Plan"``,
``mission.items[]``, ``mission.plannedHomePosition``), the Survey complex item
(``type: "ComplexItem"``, ``complexItemType: "survey"``, ``polygon`` [[lat, lon], ...],
``angle``, ``flyAlternateTransects``, ``entryLocation``, ``splitConcavePolygons``:
SurveyComplexItem.cc), its ``TransectStyleComplexItem`` (``TurnAroundDistance``,
``CameraTriggerInTurnAround``, ``HoverAndCapture``, ``Refly90Degrees``, ``FollowTerrain``
in version 1, ``TerrainAdjust*``, ``CameraShots``, ``VisualTransectPoints``, ``Items``:
TransectStyleComplexItem.cc) and its ``CameraCalc`` (``CameraName``,
``ValueSetIsDistance``, ``DistanceToSurface``, ``DistanceToSurfaceRelative`` (QGC 4.0-4.2)
or ``DistanceMode`` (4.3+: 1 relative, 2 AMSL, 3 above terrain, 4 terrain frame),
``ImageDensity`` (GSD, cm/px), ``FrontalOverlap``/``SideOverlap`` (percent), and the
camera: ``SensorWidth``/``SensorHeight`` (mm), ``ImageWidth``/``ImageHeight`` (px),
``FocalLength`` (mm), ``Landscape``, ``MinTriggerInterval``: CameraCalc.cc, CameraSpec.cc).

QGC's ``angle`` rotates lanes that start north-south clockwise: it is the lane heading from
north, exactly ``sweep_angle_deg``. QGC's generated transects and mission items are not
flown: the drone computes its own viewpoints and minimum-time trajectory.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from shapely.geometry import Polygon

from onboard.intake.model import AreaFile, AreaFileError
from onboard.intake.polygons import choose_polygon
from onboard.survey.camera import Camera

MANUAL_CAMERA = "Manual (no camera specs)"
CUSTOM_CAMERA = "Custom Camera"
DISTANCE_MODES = {
    0: "mixed",
    1: "relative to take-off",
    2: "AMSL",
    3: "above terrain (calculated)",
    4: "terrain frame",
}


def is_qgc_plan(doc: object) -> bool:
    return isinstance(doc, dict) and doc.get("fileType") == "Plan"


def _number(obj: Mapping[str, Any], key: str, where: str) -> float | None:
    value = obj.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise AreaFileError(f"{where}.{key}", f"must be a number, got {value!r}")
    return float(value)


def _survey_items(doc: dict[str, Any]) -> tuple[list[tuple[int, dict[str, Any]]], int]:
    mission = doc.get("mission")
    if not isinstance(mission, dict):
        raise AreaFileError("mission", "missing: a QGC plan keeps its items in mission.items")
    items = mission.get("items")
    if not isinstance(items, list):
        raise AreaFileError("mission.items", "missing or not a list")
    surveys = [
        (i, item)
        for i, item in enumerate(items)
        if isinstance(item, dict)
        and item.get("type") == "ComplexItem"
        and item.get("complexItemType") == "survey"
    ]
    return surveys, len(items)


def _geometry_match(spec: Mapping[str, float], cameras: Mapping[str, Camera]) -> str | None:
    """A library camera with the plan's sensor, image size and lens (within 1 %)."""
    for name, cam in cameras.items():
        width, height, focal = cam.sensor_width_mm, cam.sensor_height_mm, cam.focal_length_mm
        if width is None or height is None or focal is None:
            continue  # a field-of-view camera has no sensor to match
        pairs = (
            (spec["sensor_width_mm"], width),
            (spec["sensor_height_mm"], height),
            (spec["focal_length_mm"], focal),
            (spec["image_width_px"], cam.image_width_px),
            (spec["image_height_px"], cam.image_height_px),
        )
        if all(abs(a - b) <= 0.01 * abs(b) for a, b in pairs):
            return name
    return None


def _camera(
    calc: Mapping[str, Any],
    where: str,
    cameras: Mapping[str, Camera],
    aliases: Mapping[str, str],
    result: AreaFile,
) -> None:
    name = calc.get("CameraName")
    if not isinstance(name, str):
        raise AreaFileError(f"{where}.CameraName", "missing: QGC writes the camera's name here")
    if name == MANUAL_CAMERA:
        result.ignored.append(
            f"camera: QGC's {MANUAL_CAMERA!r} has no sensor; give --camera (else the "
            "configured survey.camera is used)"
        )
        return
    library = name if name in cameras else aliases.get(name)
    if library is not None:
        result.request["camera"] = library
        result.took.append(f"camera: {name!r} -> library camera {library!r}")
        return
    keys = {
        "sensor_width_mm": "SensorWidth",
        "sensor_height_mm": "SensorHeight",
        "focal_length_mm": "FocalLength",
        "image_width_px": "ImageWidth",
        "image_height_px": "ImageHeight",
    }
    spec: dict[str, Any] = {}
    for ours, theirs in keys.items():
        value = _number(calc, theirs, where)
        if value is None or value <= 0.0:
            raise AreaFileError(
                f"{where}.{theirs}",
                f"missing or not > 0 for camera {name!r}, which is not in the camera "
                "library; give --camera NAME",
            )
        spec[ours] = round(value) if ours.endswith("_px") else value
    match = _geometry_match(spec, cameras)
    if match is not None:
        result.request["camera"] = match
        result.took.append(
            f"camera: {name!r} has the sensor, lens and image size of library camera {match!r}"
        )
        return
    spec["name"] = "qgc-custom" if name == CUSTOM_CAMERA else name[:60]
    result.request["camera"] = spec
    result.took.append(
        f"camera: {name!r} from its sensor settings ({spec['sensor_width_mm']:g} x "
        f"{spec['sensor_height_mm']:g} mm, {spec['focal_length_mm']:g} mm lens, "
        f"{spec['image_width_px']} x {spec['image_height_px']} px; no shutter time known: "
        "give --shutter for v_blur)"
    )


def _altitude(
    calc: Mapping[str, Any],
    tsci: Mapping[str, Any],
    where: str,
    home: tuple[float, float, float] | None,
    result: AreaFile,
) -> None:
    manual = calc.get("CameraName") == MANUAL_CAMERA
    value_is_distance = bool(calc.get("ValueSetIsDistance", True)) or manual
    distance = _number(calc, "DistanceToSurface", where)
    density = _number(calc, "ImageDensity", where)
    mode = calc.get("DistanceMode")
    if mode is None:
        relative = calc.get("DistanceToSurfaceRelative", True)
        mode = 1 if relative else 2
    follow = bool(tsci.get("FollowTerrain", False)) or mode in (3, 4)
    if follow:
        result.ignored.append(
            "terrain following (FollowTerrain / DistanceMode "
            f"{DISTANCE_MODES.get(mode, mode)}): onboard flies a constant altitude above "
            "take-off; check the terrain clearance yourself"
        )
    if not value_is_distance and density is not None and not density > 0.0:
        raise AreaFileError(
            f"{where}.ImageDensity",
            f"must be > 0 cm/px, got {density:g} (ValueSetIsDistance is false: the plan "
            "gives its GSD, not DistanceToSurface)",
        )
    if not value_is_distance and density is not None:
        result.request["gsd_m"] = density / 100.0
        result.took.append(f"GSD: ImageDensity {density:g} cm/px (altitude follows from it)")
        return
    if distance is None or distance <= 0.0:
        raise AreaFileError(
            f"{where}.DistanceToSurface", "missing or not > 0 (no altitude and no GSD)"
        )
    if mode == 2:
        if home is None:
            raise AreaFileError(
                f"{where}.DistanceToSurface",
                "is AMSL (DistanceMode 2) and the plan has no plannedHomePosition to make it "
                "relative; give --altitude",
            )
        above = distance - home[2]
        result.request["altitude_m"] = above
        result.took.append(
            f"altitude: DistanceToSurface {distance:g} m AMSL - planned home {home[2]:g} m "
            f"= {above:g} m above take-off"
        )
        return
    result.request["altitude_m"] = distance
    result.took.append(f"altitude: DistanceToSurface {distance:g} m above take-off")


def _planned_home(
    mission: Mapping[str, Any], result: AreaFile
) -> tuple[float, float, float] | None:
    planned = mission.get("plannedHomePosition")
    if (
        isinstance(planned, list)
        and len(planned) >= 3
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in planned[:3])
    ):
        result.home = (float(planned[0]), float(planned[1]), float(planned[2]))
    return result.home


def _survey_polygon(item: Mapping[str, Any], where: str, result: AreaFile) -> None:
    polygon = item.get("polygon")
    if not isinstance(polygon, list):
        raise AreaFileError(f"{where}.polygon", "no usable polygon: the Survey item has none")
    try:
        ring = [(float(p[1]), float(p[0])) for p in polygon]
    except (TypeError, ValueError, IndexError):
        raise AreaFileError(
            f"{where}.polygon", "no usable polygon: must be [[lat, lon], ...]"
        ) from None
    for lon, lat in ring:  # before shapely, which warns on stderr of a NaN it is given
        if not (math.isfinite(lon) and math.isfinite(lat)):
            raise AreaFileError(
                f"{where}.polygon",
                f"no usable polygon: vertex ({lon}, {lat}) is not a longitude, latitude pair",
            )
    shape = Polygon(ring) if len(ring) >= 3 else Polygon()
    choose_polygon([(f"{where}.polygon", shape)], f"{where}.polygon", result)


def _overlaps_and_angle(
    calc: Mapping[str, Any],
    item: Mapping[str, Any],
    calc_where: str,
    where: str,
    result: AreaFile,
) -> float | None:
    """What QGC's CameraCalc and the item's angle say of the pattern; the angle, if any."""
    manual = calc.get("CameraName") == MANUAL_CAMERA
    for ours, theirs in (("overlap_front", "FrontalOverlap"), ("overlap_side", "SideOverlap")):
        value = _number(calc, theirs, calc_where)
        if value is not None and not manual:
            result.request[ours] = value / 100.0
            result.took.append(f"{ours.replace('_', ' ')}: {theirs} {value:g} %")
    if manual:
        result.ignored.append(
            "AdjustedFootprintSide / AdjustedFootprintFrontal: lane and trigger spacing come "
            "from the camera and the overlaps (give --overlap-front/--overlap-side)"
        )
    angle = _number(item, "angle", where)
    if angle is not None:
        result.request["sweep_angle_deg"] = angle
        result.took.append(f"sweep angle: angle {angle:g} deg (lane heading from north)")
    if calc.get("Landscape") is False:
        result.ignored.append(
            "Landscape false: onboard flies landscape (the image width across the lanes)"
        )
    interval = _number(calc, "MinTriggerInterval", calc_where)
    if interval:
        result.ignored.append(
            f"MinTriggerInterval {interval:g} s: not enforced; check the camera keeps up"
        )
    return angle


def _ignored_transect_options(
    tsci: Mapping[str, Any],
    item: Mapping[str, Any],
    where: str,
    angle: float | None,
    result: AreaFile,
) -> None:
    turnaround = _number(tsci, "TurnAroundDistance", where)
    if turnaround:
        result.ignored.append(
            f"TurnAroundDistance {turnaround:g} m: the minimum-time trajectory plans its own turns"
        )
    if tsci.get("HoverAndCapture"):
        result.ignored.append(
            "HoverAndCapture: pictures are taken in motion, below v_blur (max_blur_px bounds "
            "the blur)"
        )
    if tsci.get("CameraTriggerInTurnAround"):
        result.ignored.append("CameraTriggerInTurnAround: pictures are taken only at viewpoints")
    if tsci.get("Refly90Degrees"):
        result.ignored.append(
            "Refly90Degrees: no cross-hatch pass; submit a second request with "
            f"--sweep-angle {((angle or 0.0) + 90.0) % 180.0:g}"
        )
    if item.get("flyAlternateTransects"):
        result.ignored.append("flyAlternateTransects: onboard orders the lanes itself")
    if tsci.get("Items") or tsci.get("VisualTransectPoints"):
        result.ignored.append(
            "QGC's transects and mission items: the drone computes its own viewpoints"
        )


def _ignored_plan_parts(
    doc: Mapping[str, Any],
    surveys: list[tuple[int, dict[str, Any]]],
    n_items: int,
    result: AreaFile,
) -> None:
    others = n_items - len(surveys)
    if others:
        result.ignored.append(
            f"{others} other mission item{'s' if others != 1 else ''} (take-off, waypoints, "
            "commands): only the survey is flown"
        )
    for index, _ in surveys[1:]:
        result.ignored.append(f"mission.items[{index}]: a second survey; submit it separately")
    fence = doc.get("geoFence")
    if isinstance(fence, dict) and (fence.get("polygons") or fence.get("circles")):
        result.ignored.append("geoFence: the drone uses its configured geofence")
    rally = doc.get("rallyPoints")
    if isinstance(rally, dict) and rally.get("points"):
        result.ignored.append("rallyPoints")


def read_qgc_plan(
    doc: dict[str, Any],
    cameras: Mapping[str, Camera],
    aliases: Mapping[str, str],
) -> AreaFile:
    """A parsed ``.plan`` -> request of its first Survey item (see the module doc)."""
    result = AreaFile(format="QGroundControl plan", request={})
    surveys, n_items = _survey_items(doc)
    if not surveys:
        raise AreaFileError(
            "mission.items",
            f"no usable polygon: none of the {n_items} items is a Survey "
            '(type "ComplexItem", complexItemType "survey")',
        )
    index, item = surveys[0]
    where = f"mission.items[{index}]"
    home = _planned_home(doc["mission"], result)
    _survey_polygon(item, where, result)
    tsci = item.get("TransectStyleComplexItem")
    if not isinstance(tsci, dict):
        raise AreaFileError(f"{where}.TransectStyleComplexItem", "missing (QGC 4.x writes it)")
    calc = tsci.get("CameraCalc")
    if not isinstance(calc, dict):
        raise AreaFileError(f"{where}.TransectStyleComplexItem.CameraCalc", "missing")
    calc_where = f"{where}.TransectStyleComplexItem.CameraCalc"
    _camera(calc, calc_where, cameras, aliases, result)
    _altitude(calc, tsci, calc_where, home, result)
    angle = _overlaps_and_angle(calc, item, calc_where, where, result)
    _ignored_transect_options(tsci, item, where, angle, result)
    _ignored_plan_parts(doc, surveys, n_items, result)
    return result
