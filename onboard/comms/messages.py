"""Every message type, defined once and used for Zenoh, MCAP and the CLI.

msgspec structs: decoding is validation, so a malformed request never reaches the mission
logic; ``forbid_unknown_fields`` turns a typo into a refusal instead of a silent default.
"""

from __future__ import annotations

from typing import Literal

import msgspec


class _Message(msgspec.Struct, forbid_unknown_fields=True, kw_only=True, omit_defaults=False):
    pass


class CameraSpec(_Message):
    """A camera given in full in a request, by sensor geometry or by field of view.

    Either ``sensor_width_mm``, ``sensor_height_mm`` and ``focal_length_mm``, or
    ``hfov_deg`` and ``vfov_deg``; always the image size in pixels.
    """

    name: str = "custom"
    image_width_px: int
    image_height_px: int
    sensor_width_mm: float | None = None
    sensor_height_mm: float | None = None
    focal_length_mm: float | None = None
    hfov_deg: float | None = None
    vfov_deg: float | None = None
    shutter_s: float | None = None


class RequestLimits(_Message):
    """Per-mission overrides of the configured vehicle limits (never above them)."""

    u_max: float | None = None
    v_max: float | None = None


class SurveyRequest(_Message):
    """What a ground station asks the drone to survey.

    The area is either WGS-84 (``area``: ``[[lat, lon], ...]`` degrees, about ``home`` or
    the vehicle's home) or local (``area_ned``: ``[[n, e], ...]`` metres about home).
    Quality is ``gsd_m`` (ground sample distance, m/px) or ``altitude_m`` (above take-off).
    """

    area: list[tuple[float, float]] | None = None
    area_ned: list[tuple[float, float]] | None = None
    holes: list[list[tuple[float, float]]] | None = None
    holes_ned: list[list[tuple[float, float]]] | None = None
    home: tuple[float, float, float] | None = None
    camera: str | CameraSpec | None = None
    shutter_s: float | None = None
    gsd_m: float | None = None
    altitude_m: float | None = None
    overlap_front: float | None = None
    overlap_side: float | None = None
    max_blur_px: float | None = None
    sweep_angle_deg: float | None = None
    limits: RequestLimits | None = None
    end_action: Literal["hold", "land", "rtl"] | None = None
    start: bool = False
    name: str | None = None
