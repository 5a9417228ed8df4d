"""GeoJSON (RFC 7946) -> a survey request, parsed and checked by the ``geojson`` package.

A Polygon or MultiPolygon geometry, a Feature with one, or a FeatureCollection of them;
holes are the polygon's inner rings. Coordinates are [lon, lat] (RFC 7946 section 3.1.1).
"""

from __future__ import annotations

from typing import Any

from onboard.intake.model import AreaFile, AreaFileError
from onboard.intake.polygons import choose_polygon, labelled_polygons

GEOJSON_TYPES = frozenset(
    {
        "Feature",
        "FeatureCollection",
        "Polygon",
        "MultiPolygon",
        "GeometryCollection",
        "Point",
        "MultiPoint",
        "LineString",
        "MultiLineString",
    }
)


def is_geojson(doc: object) -> bool:
    return isinstance(doc, dict) and doc.get("type") in GEOJSON_TYPES


def read_geojson(text: str, source: str = "GeoJSON") -> AreaFile:
    import geojson

    try:
        obj = geojson.loads(text)
    except (ValueError, TypeError) as error:
        raise AreaFileError(source, f"not readable GeoJSON ({error})") from None
    except RecursionError:  # a valid polygon under properties nested thousands deep
        raise AreaFileError(source, "not readable GeoJSON (nested too deeply)") from None
    if not getattr(obj, "is_valid", False):
        errors = obj.errors() if hasattr(obj, "errors") else "unknown"
        raise AreaFileError(source, f"no usable polygon: not valid GeoJSON ({errors})")
    result = AreaFile(format="GeoJSON", request={})
    features: list[tuple[str, Any]]
    if obj["type"] == "FeatureCollection":
        features = [
            (_feature_label(f, i), f.get("geometry")) for i, f in enumerate(obj["features"])
        ]
    elif obj["type"] == "Feature":
        features = [(_feature_label(obj, None), obj.get("geometry"))]
    else:
        features = [(obj["type"], obj)]
    candidates, skipped = labelled_polygons(features)
    if not candidates:
        detail = f" ({'; '.join(skipped)})" if skipped else ""
        raise AreaFileError(
            source, f"no usable polygon: no Polygon or MultiPolygon geometry{detail}"
        )
    choose_polygon(candidates, source, result)
    result.ignored.extend(skipped)
    if obj["type"] == "Feature":
        name = (obj.get("properties") or {}).get("name")
        if isinstance(name, str) and name.strip():
            result.request["name"] = name.strip()[:200]
    return result


def _feature_label(feature: Any, index: int | None) -> str:
    properties = feature.get("properties") or {}
    name = properties.get("name") if isinstance(properties, dict) else None
    where = f"feature {index}" if index is not None else "feature"
    return f"{where} {name!r}" if isinstance(name, str) else where
