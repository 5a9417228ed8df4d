"""Survey areas from the tools pilots use: QGroundControl plans, KML/KMZ, GeoJSON.

Each reader turns a file into the SurveyRequest our API takes (``load_request``), and
says what it took and what it ignored; the request is then checked by the same
decoder as any other (``mission.request.decode_request``). Kept out of ``survey/``:
reading files is I/O.
"""

from onboard.intake.load import LoadedRequest, load_request, read_area_file, report_lines
from onboard.intake.model import AreaFile, AreaFileError
from onboard.intake.options import (
    Overrides,
    add_override_arguments,
    apply_overrides,
    overrides_from_args,
)

__all__ = [
    "AreaFile",
    "AreaFileError",
    "LoadedRequest",
    "Overrides",
    "add_override_arguments",
    "apply_overrides",
    "load_request",
    "overrides_from_args",
    "read_area_file",
    "report_lines",
]
