"""The files the package reads at run time: the documented default config (onboard.toml),
the camera library (cameras.toml) and the vehicle profiles (vehicles.toml).

Found through ``importlib.resources``, so an installed wheel reads the same files a
checkout does; they ship as package data (pyproject.toml).
"""

from __future__ import annotations

import sys
from importlib.resources import files

if sys.version_info >= (3, 11):
    from importlib.resources.abc import Traversable
else:  # pragma: no cover - Python 3.10 on the Jetson
    from importlib.abc import Traversable

__all__ = ["Traversable", "resource"]


def resource(name: str) -> Traversable:
    """One of the package's own files, e.g. ``resource("cameras.toml")``."""
    return files(__name__) / name
