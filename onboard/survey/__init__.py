"""Where the pictures must be taken: pure survey geometry, no time, no I/O.

``camera`` (GSD, footprint, v_blur), ``coverage`` (area -> ordered viewpoints), ``geo``
(WGS-84 <-> local NED). Nothing here imports another room. The names below are loaded on
first use, so that the wire messages, which import ``camera`` for the camera's fields, do
not pay for shapely and numpy.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "camera": ("Camera", "v_blur"),
    "coverage": ("SurveyGrid", "area_polygon", "footprint_polygon", "survey_grid"),
    "errors": ("GeofenceError", "SurveyError"),
    "geo": ("geodetic_to_ned", "ned_to_geodetic"),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(_MODULE_OF)


def __getattr__(name: str) -> Any:
    if name in _MODULE_OF:
        return getattr(importlib.import_module(f"{__name__}.{_MODULE_OF[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
