"""The camera library, ``cameras.toml``: names a request can use -> cameras.

Kept out of ``survey/`` (which does no I/O). A library error names the file, the camera
and the key, so a typo in the library cannot fly a wrong GSD.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from onboard.config import ConfigError, read_library
from onboard.resources import Traversable, resource
from onboard.survey.camera import Camera
from onboard.survey.errors import SurveyError

DEFAULT_CAMERA_LIBRARY_PATH = resource("cameras.toml")

_FLOAT_KEYS = (
    "sensor_width_mm",
    "sensor_height_mm",
    "focal_length_mm",
    "hfov_deg",
    "vfov_deg",
    "shutter_s",
)
_INT_KEYS = ("image_width_px", "image_height_px")
_KEYS = frozenset((*_FLOAT_KEYS, *_INT_KEYS, "model", "aliases"))


def camera_from_mapping(name: str, entry: Mapping[str, Any]) -> Camera:
    """One library entry -> Camera; errors are ``SurveyError`` with field ``camera.KEY``."""
    unknown = sorted(set(entry) - _KEYS)
    if unknown:
        raise SurveyError(f"camera.{unknown[0]}", "unknown key")
    for key in _INT_KEYS:
        if key not in entry:
            raise SurveyError(f"camera.{key}", "missing")
    kwargs: dict[str, Any] = {}
    for key in _FLOAT_KEYS:
        value = entry.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))):
            raise SurveyError(f"camera.{key}", f"must be a number, got {value!r}")
        kwargs[key] = None if value is None else float(value)
    model = entry.get("model", "")
    if not isinstance(model, str):
        raise SurveyError("camera.model", f"must be a string, got {model!r}")
    return Camera(
        name=name,
        image_width_px=entry["image_width_px"],
        image_height_px=entry["image_height_px"],
        model=model,
        **kwargs,
    )


def _library(path: str | Path | None) -> tuple[Path | Traversable, dict[str, dict[str, Any]]]:
    where = Path(path) if path is not None else DEFAULT_CAMERA_LIBRARY_PATH
    return where, read_library(where, "camera library", "camera", "camera keys")


def load_camera_library(path: str | Path | None = None) -> dict[str, Camera]:
    """Read the camera library (default: the package's ``resources/cameras.toml``)."""
    where, tables = _library(path)
    cameras: dict[str, Camera] = {}
    for name, entry in tables.items():
        try:
            cameras[name] = camera_from_mapping(name, entry)
        except SurveyError as error:
            key = error.field.removeprefix("camera.")
            at = name if key == "camera" else f"{name}.{key}"
            raise ConfigError(f"{where}: {at}: {error.message}") from None
    return cameras


def load_camera_aliases(path: str | Path | None = None) -> dict[str, str]:
    """Other tools' names for library cameras (``aliases = ["Sony DSC-RX1R II 35mm"]``):
    a QGroundControl plan names its camera by QGC's canonical name, not ours."""
    cameras = load_camera_library(path)
    where, tables = _library(path)
    aliases: dict[str, str] = {}
    for name, entry in tables.items():
        names = entry.get("aliases", [])
        if not isinstance(names, list) or not all(isinstance(a, str) and a for a in names):
            raise ConfigError(f"{where}: {name}.aliases: must be a list of names")
        for alias in names:
            if alias in cameras or aliases.get(alias, name) != name:
                raise ConfigError(f"{where}: {name}.aliases: {alias!r} already names a camera")
            aliases[alias] = name
    return aliases
