"""Polygons from any reader -> the request's ``area`` / ``holes`` ([[lat, lon], ...]).

Readers hand over shapely geometries in (lon, lat) order, as KML and GeoJSON store them;
this is the one place that picks the polygon to survey and swaps to the request's
(lat, lon). A request surveys one area, so of several polygons the largest is taken
and the others are reported as ignored, never merged.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from shapely.geometry import GeometryCollection, MultiPolygon, Polygon, shape
from shapely.geometry.base import BaseGeometry
from shapely.validation import explain_validity

from onboard.intake.model import AreaFile, AreaFileError


def polygon_parts(geometry: BaseGeometry) -> tuple[list[Polygon], list[str]]:
    """The polygons in a geometry (nested collections walked), and what else was there."""
    polygons: list[Polygon] = []
    others: list[str] = []
    stack = [geometry]
    while stack:
        geom = stack.pop(0)
        if isinstance(geom, Polygon):
            polygons.append(geom)
        elif isinstance(geom, (MultiPolygon, GeometryCollection)):
            stack.extend(geom.geoms)
        elif not geom.is_empty:
            others.append(geom.geom_type)
    return polygons, others


def labelled_polygons(
    geometries: Iterable[tuple[str, Mapping[str, Any] | None]],
) -> tuple[list[tuple[str, Polygon]], list[str]]:
    """Each labelled GeoJSON-like geometry (``__geo_interface__``) -> its polygons, labelled
    (``part 2`` when it has several), and a line for each thing that is not an area."""
    candidates: list[tuple[str, Polygon]] = []
    skipped: list[str] = []
    for label, geometry in geometries:
        if geometry is None:
            skipped.append(f"{label}: no geometry")
            continue
        polygons, others = polygon_parts(shape(geometry))
        for k, polygon in enumerate(polygons):
            suffix = f" part {k + 1}" if len(polygons) > 1 else ""
            candidates.append((f"{label}{suffix}", polygon))
        if others:
            skipped.append(f"{label}: {', '.join(others)} (not an area)")
    return candidates, skipped


def _ring_latlon(coords: Iterable[Any]) -> list[list[float]]:
    ring = [[float(p[1]), float(p[0])] for p in coords]
    if len(ring) > 1 and ring[0] == ring[-1]:
        ring = ring[:-1]  # the request's rings are open; KML/GeoJSON repeat the first vertex
    return ring


def _area_m2(polygon: Polygon) -> float:
    """Area in m^2 on the WGS-84 tangent plane at the polygon (as the survey room sees it)."""
    import numpy as np

    from onboard.survey.geo import geodetic_to_ned

    point = polygon.representative_point()
    home = (point.y, point.x, 0.0)

    def ring(coords: Iterable[Any]) -> list[tuple[float, float]]:
        xy = np.asarray([(p[0], p[1]) for p in coords], dtype=float)
        ned = geodetic_to_ned(xy[:, 1], xy[:, 0], np.zeros(len(xy)), home)
        return [(float(e), float(n)) for n, e in ned[:, :2]]

    local = Polygon(ring(polygon.exterior.coords), [ring(r.coords) for r in polygon.interiors])
    return float(local.area)


def choose_polygon(candidates: list[tuple[str, Polygon]], source: str, result: AreaFile) -> None:
    """Put the largest usable candidate into ``result.request``; say what was skipped.

    ``candidates`` are (label, polygon in lon/lat); a candidate is unusable when it has
    fewer than 3 distinct vertices, is not a valid polygon, or lies off the globe.
    """
    usable: list[tuple[str, Polygon]] = []
    for label, polygon in candidates:
        problem = polygon_problem(polygon)
        if problem is None:
            usable.append((label, polygon))
        else:
            result.ignored.append(f"{label}: {problem}")
    if not usable:
        why = "; ".join(result.ignored[-len(candidates) :]) if candidates else ""
        raise AreaFileError(
            source, "no usable polygon" + (f" ({why})" if why else " (the file has no polygon)")
        )
    usable.sort(key=lambda item: _area_m2(item[1]), reverse=True)
    label, polygon = usable[0]
    result.request["area"] = _ring_latlon(polygon.exterior.coords)
    holes = [_ring_latlon(ring.coords) for ring in polygon.interiors]
    if holes:
        result.request["holes"] = holes
    result.took.append(
        f"area: {label}, {len(result.request['area'])} vertices, {_area_m2(polygon):.0f} m^2"
        + (f", {len(holes)} hole{'s' if len(holes) != 1 else ''}" if holes else "")
    )
    for other, poly in usable[1:]:
        result.ignored.append(
            f"{other} ({_area_m2(poly):.0f} m^2): a request surveys one area (the largest "
            "is taken); submit the others separately"
        )


def polygon_problem(polygon: Polygon) -> str | None:
    """Why a (lon, lat) polygon cannot be surveyed, or None."""
    if polygon.is_empty:
        return "empty polygon"
    coords = list(polygon.exterior.coords)
    distinct = {(round(x, 9), round(y, 9)) for x, y, *_ in coords}
    if len(distinct) < 3:
        return f"outer boundary has {len(distinct)} distinct vertices; a polygon needs 3"
    for x, y, *_ in coords:
        if not (-180.0 <= x <= 180.0 and -90.0 <= y <= 90.0):
            return f"vertex ({x:g}, {y:g}) is not a longitude, latitude pair"
    if not polygon.is_valid:
        return f"not a valid polygon ({explain_validity(polygon)})"
    if polygon.area <= 0.0:
        return "polygon has no area"
    return None
