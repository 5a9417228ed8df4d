"""Bytes of any supported survey file -> the SurveyRequest JSON the drone is sent.

The format is told by the content (a zip is a KMZ, XML is KML, JSON with
``fileType: "Plan"`` is a QGroundControl plan, GeoJSON types are GeoJSON, any other JSON
object is our own SurveyRequest), so ``-`` (stdin) works as well as a file name. The
result is checked by the same decoder the daemon runs (``mission.request``), so a file
that would be refused in the air is refused on the ground, naming the field.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass

from onboard.intake.geojson_area import is_geojson, read_geojson
from onboard.intake.kml import read_kml, read_kmz
from onboard.intake.model import AreaFile, AreaFileError
from onboard.intake.options import Overrides, apply_overrides
from onboard.intake.qgc import is_qgc_plan, read_qgc_plan
from onboard.mission.request import RequestError, decode_request
from onboard.survey.camera import Camera

REQUEST_FORMAT = "SurveyRequest JSON"


@dataclass
class LoadedRequest:
    """``payload`` is what goes on the wire (the original bytes when nothing changed)."""

    area: AreaFile
    payload: bytes

    @property
    def is_request_json(self) -> bool:
        return self.area.format == REQUEST_FORMAT


def read_area_file(
    data: bytes, cameras: Mapping[str, Camera], aliases: Mapping[str, str]
) -> AreaFile:
    head = data.lstrip(b"\xef\xbb\xbf \t\r\n")[:5]
    if data[:4] == b"PK\x03\x04":
        return read_kmz(data)
    if head.startswith(b"<"):
        return read_kml(data)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        raise AreaFileError(
            "file", f"not UTF-8 (byte {error.start}): not JSON, KML, KMZ or a QGC plan"
        ) from None
    try:
        doc = json.loads(text)
    except ValueError as error:
        raise AreaFileError(
            "file", f"not JSON, KML, KMZ or a QGC plan (JSON error: {error})"
        ) from None
    except RecursionError:  # Python's json recurses once per nesting level
        raise AreaFileError("file", "JSON nested too deeply to be a survey file") from None
    if is_qgc_plan(doc):
        return read_qgc_plan(doc, cameras, aliases)
    if is_geojson(doc):
        return read_geojson(text)
    if isinstance(doc, dict):
        return AreaFile(format=REQUEST_FORMAT, request=doc)
    raise AreaFileError("file", f"a JSON {type(doc).__name__}, not an object")


def load_request(
    data: bytes,
    cameras: Mapping[str, Camera],
    aliases: Mapping[str, str],
    overrides: Overrides,
    *,
    start: bool = False,
    name: str | None = None,
) -> LoadedRequest:
    """Read, complete with ``overrides``, and (for area files) validate.

    A SurveyRequest JSON with nothing to change is passed through byte for byte (the
    daemon and ``onboard grid`` decode it themselves); area files are always re-encoded
    and checked here first.
    """
    area = read_area_file(data, cameras, aliases)
    if area.format == REQUEST_FORMAT:
        if not overrides.any() and not start:
            return LoadedRequest(area, data)
        apply_overrides(area, overrides)
        if start:
            area.request["start"] = True
        return LoadedRequest(area, json.dumps(area.request).encode())
    apply_overrides(area, overrides)
    if name and not area.request.get("name"):
        area.request["name"] = name[:200]
    if "gsd_m" not in area.request and "altitude_m" not in area.request:
        raise AreaFileError(
            "gsd_m",
            f"the {area.format} gives no altitude or GSD: give --gsd CM_PER_PX or --altitude M",
        )
    if start:
        area.request["start"] = True
    payload = json.dumps(area.request).encode()
    try:
        decode_request(payload)
    except RequestError as error:
        raise AreaFileError(error.field or "request", error.message) from None
    return LoadedRequest(area, payload)


def report_lines(area: AreaFile, source: str) -> list[str]:
    """What the command prints about the file before anything else."""
    lines = [f"{source}: {area.format}"]
    lines += [f"  took:    {line}" for line in area.took]
    lines += [f"  ignored: {line}" for line in area.ignored]
    return lines
