"""KML (Google Earth) and KMZ -> a survey request, parsed by fastkml.

Every Placemark's Polygon or MultiGeometry is a candidate (holes are its
``innerBoundaryIs`` rings); the largest is surveyed. A KMZ is a zip whose main document is
``doc.kml`` (or else its first ``.kml`` entry), as Google Earth writes it.
"""

from __future__ import annotations

import io
import logging
import re
import zipfile
from typing import Any

from onboard.intake.model import AreaFile, AreaFileError
from onboard.intake.polygons import choose_polygon, labelled_polygons

MAX_KML_BYTES = 50_000_000
"""A field boundary is kilobytes; a zip bomb in a KMZ must not exhaust the ground station."""


def _placemarks(feature: Any, path: str) -> list[tuple[str, Any]]:
    found: list[tuple[str, Any]] = []
    for child in getattr(feature, "features", None) or []:
        name = getattr(child, "name", None) or type(child).__name__
        label = f"{path}/{name}" if path else name
        if hasattr(child, "kml_geometry"):
            found.append((label, child))
        found.extend(_placemarks(child, label))
    return found


def _geo_interface(placemark: Any) -> dict[str, Any] | None:
    geometry = getattr(placemark, "geometry", None)
    return None if geometry is None else dict(geometry.__geo_interface__)


def read_kml(data: bytes, source: str = "KML") -> AreaFile:
    from fastkml import config as fastkml_config
    from fastkml import kml
    from lxml import etree

    # Google Earth writes the OGC namespace; older files carry Google's own
    # (earth.google.com/kml/2.x) or none: fastkml is told which one the root uses.
    parser = etree.XMLParser(resolve_entities=False, no_network=True)
    try:
        root = etree.fromstring(data, parser=parser)
    except etree.XMLSyntaxError as error:
        raise AreaFileError(source, f"not a readable KML document ({error})") from None
    name = etree.QName(root)
    if name.localname != "kml":
        raise AreaFileError(
            source, f"not a KML document (its root element is <{name.localname}>, not <kml>)"
        )
    ns = f"{{{name.namespace}}}" if name.namespace else ""
    fastkml_log = logging.getLogger("fastkml")
    level = fastkml_log.level
    fastkml_log.setLevel(logging.CRITICAL)  # it logs what it raises, element and all
    try:
        # the root already parsed without entities or network: fastkml reads that tree
        document = kml.KML.class_from_element(
            ns=ns, name_spaces={**fastkml_config.NAME_SPACES, "kml": ns}, element=root, strict=True
        )
    except Exception as error:  # fastkml raises several types for a malformed document
        raise AreaFileError(source, f"not a readable KML document ({_one_line(error)})") from None
    finally:
        fastkml_log.setLevel(level)
    result = AreaFile(format=source, request={})
    candidates, skipped = labelled_polygons(
        (f"placemark {label!r}", _geo_interface(placemark))
        for label, placemark in _placemarks(document, "")
    )
    if not candidates:
        detail = f" ({'; '.join(skipped)})" if skipped else ""
        raise AreaFileError(source, f"no usable polygon: no Placemark has a Polygon{detail}")
    choose_polygon(candidates, source, result)
    result.ignored.extend(skipped)
    if any(len(p.exterior.coords[0]) > 2 for _, p in candidates):
        result.ignored.append("KML altitudes: the survey altitude comes from the GSD or --altitude")
    name = getattr(document.features[0], "name", None) if document.features else None
    if isinstance(name, str) and name.strip():
        result.request["name"] = name.strip()[:200]
    return result


def read_kmz(data: bytes, source: str = "KMZ") -> AreaFile:
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except zipfile.BadZipFile as error:
        raise AreaFileError(source, f"not a readable KMZ (zip) archive ({error})") from None
    with archive:
        names = [n for n in archive.namelist() if n.lower().endswith(".kml")]
        if not names:
            raise AreaFileError(source, "no usable polygon: the KMZ holds no .kml document")
        main = "doc.kml" if "doc.kml" in names else names[0]
        info = archive.getinfo(main)
        if info.file_size > MAX_KML_BYTES:
            raise AreaFileError(
                source, f"{main} is {info.file_size} bytes; at most {MAX_KML_BYTES} accepted"
            )
        kml_bytes = archive.read(main)
    result = read_kml(kml_bytes, f"{source} {main}")
    result.format = "KMZ"
    others = [n for n in names if n != main]
    if others:
        result.ignored.append(f"other KML documents in the KMZ: {', '.join(others)}")
    return result


def _one_line(error: Exception, limit: int = 200) -> str:
    """fastkml's message on one line: it quotes the offending element whole (namespaces,
    newlines, every coordinate), which is shortened here to its tag."""
    text = re.sub(r"'<([\w:]+)[^']*'", r"<\1>", str(error))
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."
