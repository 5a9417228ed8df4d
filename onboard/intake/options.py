"""Command-line settings that complete or override what a survey file says.

Units are the pilot's (cm/px, percent, "1/1000" s), converted here to the request's SI
fields; every bad value is refused with the option's name, before anything is sent.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, fields
from typing import Any

from onboard.intake.model import AreaFile, AreaFileError


@dataclass(frozen=True)
class Overrides:
    camera: str | None = None
    gsd_m: float | None = None
    altitude_m: float | None = None
    overlap_front: float | None = None
    overlap_side: float | None = None
    sweep_angle_deg: float | None = None
    shutter_s: float | None = None
    max_blur_px: float | None = None

    def any(self) -> bool:
        return any(getattr(self, f.name) is not None for f in fields(self))


OPTION_OF = {
    "camera": "--camera",
    "gsd_m": "--gsd",
    "altitude_m": "--altitude",
    "overlap_front": "--overlap-front",
    "overlap_side": "--overlap-side",
    "sweep_angle_deg": "--sweep-angle",
    "shutter_s": "--shutter",
    "max_blur_px": "--max-blur",
}


def add_override_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group(
        "survey settings (override the file, or complete a KML/GeoJSON area)"
    )
    group.add_argument(
        "--camera", metavar="NAME", help="camera from onboard/resources/cameras.toml"
    )
    group.add_argument("--gsd", metavar="CM_PER_PX", help="ground sample distance, cm/px")
    group.add_argument("--altitude", metavar="M", help="altitude above take-off, m")
    group.add_argument("--overlap-front", metavar="PERCENT", help="front overlap, %%")
    group.add_argument("--overlap-side", metavar="PERCENT", help="side overlap, %%")
    group.add_argument(
        "--sweep-angle", metavar="DEG", help="lane heading from north, deg (QGC's angle)"
    )
    group.add_argument("--shutter", metavar="S", help="exposure time: 0.001 or 1/1000 s")
    group.add_argument("--max-blur", metavar="PX", help="largest motion blur allowed, px")


def _number(text: str, option: str) -> float:
    try:
        if "/" in text:
            top, bottom = text.split("/", 1)
            value = float(top) / float(bottom)
        else:
            value = float(text)
    except (ValueError, ZeroDivisionError):
        raise AreaFileError(option, f"must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise AreaFileError(option, f"must be a finite number, got {text!r}")
    return value


def overrides_from_args(args: argparse.Namespace) -> Overrides:
    """Parse and range-check the options; ``AreaFileError(option, ...)`` on a bad one."""

    def get(name: str) -> str | None:
        value = getattr(args, name, None)
        return None if value is None else str(value)

    values: dict[str, Any] = {}
    camera = get("camera")
    if camera is not None:
        if not camera.strip():
            raise AreaFileError("--camera", "must name a camera")
        values["camera"] = camera.strip()
    if (text := get("gsd")) is not None:
        gsd = _number(text, "--gsd")
        if not 0.0 < gsd <= 100.0:
            raise AreaFileError("--gsd", f"must be in (0, 100] cm/px, got {text}")
        values["gsd_m"] = gsd / 100.0
    if (text := get("altitude")) is not None:
        altitude = _number(text, "--altitude")
        if altitude <= 0.0:
            raise AreaFileError("--altitude", f"must be > 0 m above take-off, got {text}")
        values["altitude_m"] = altitude
    if "gsd_m" in values and "altitude_m" in values:
        raise AreaFileError("--gsd", "give --gsd or --altitude, not both")
    for key, name in (("overlap_front", "overlap_front"), ("overlap_side", "overlap_side")):
        if (text := get(name)) is not None:
            option = OPTION_OF[key]
            percent = _number(text, option)
            if not 0.0 <= percent <= 95.0:
                raise AreaFileError(option, f"must be a percentage in [0, 95], got {text}")
            if 0.0 < percent < 1.0:  # 0.8 meant 80 %: a request file's fraction, typed here
                raise AreaFileError(
                    option,
                    f"is a percentage: {text} % overlaps nothing (for {percent * 100:g} % "
                    f"give {option} {percent * 100:g})",
                )
            values[key] = percent / 100.0
    if (text := get("sweep_angle")) is not None:
        values["sweep_angle_deg"] = _number(text, "--sweep-angle")
    if (text := get("shutter")) is not None:
        shutter = _number(text, "--shutter")
        if not 0.0 < shutter <= 1.0:
            raise AreaFileError("--shutter", f"must be in (0, 1] s, got {text}")
        values["shutter_s"] = shutter
    if (text := get("max_blur")) is not None:
        blur = _number(text, "--max-blur")
        if blur <= 0.0:
            raise AreaFileError("--max-blur", f"must be > 0 px, got {text}")
        values["max_blur_px"] = blur
    return Overrides(**values)


def _describe(key: str, value: Any) -> str:
    if key == "gsd_m":
        return f"{value * 100:g} cm/px"
    if key in ("overlap_front", "overlap_side"):
        return f"{value * 100:g} %"
    if key == "altitude_m":
        return f"{value:g} m"
    if key == "shutter_s":
        return f"1/{1 / value:.0f} s" if value < 1 else f"{value:g} s"
    return f"{value}"


def apply_overrides(area: AreaFile, overrides: Overrides) -> None:
    """Options win over the file; GSD and altitude replace each other (one is asked)."""
    request = area.request
    for f in fields(overrides):
        value = getattr(overrides, f.name)
        if value is None:
            continue
        option = OPTION_OF[f.name]
        replaced_key = f.name
        replaced = request.get(f.name)
        other = {"gsd_m": "altitude_m", "altitude_m": "gsd_m"}.get(f.name)
        if other is not None and replaced is None:
            replaced_key, replaced = other, request.pop(other, None)
        request[f.name] = value
        note = "" if replaced is None else f" (replaces the file's {_was(replaced_key, replaced)})"
        area.took.append(f"{f.name}: {_describe(f.name, value)} from {option}{note}")


def _was(key: str, value: Any) -> str:
    """The file's value in the option's units (a request file's overlap is a fraction, the
    option's a percentage): "0.6" beside "60 %" read as a typo."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return _describe(key, value)
    return repr(value)
