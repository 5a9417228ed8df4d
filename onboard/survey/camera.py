"""Nadir pinhole camera: ground sample distance, footprint and the motion-blur speed.

A camera is given either by its sensor (width, height, focal length in mm) or by its field of
view (horizontal, vertical in degrees), always with the image size in pixels. Internally
both become the ground extent per metre of altitude along each image axis, so every formula
below is one multiplication and the two descriptions can never disagree.

Conventions (as QGroundControl's Survey): "width" is the image x axis (``image_width_px``),
"height" the image y axis. GSD is the spec formula ``GSD = sensor_width * H /
(focal * image_width)``, i.e. along the image width.
"""

from __future__ import annotations

import math

import msgspec

from onboard.survey.errors import SurveyError

MAX_SENSOR_MM = 100.0  # larger than any medium-format back flown on a multicopter
MAX_FOCAL_MM = 2000.0
MAX_FOV_DEG = 170.0  # beyond this a pinhole model is meaningless (fisheye)
MAX_IMAGE_PX = 100_000
MAX_SHUTTER_S = 1.0  # a longer exposure cannot be flown without blur anyway
# No camera exposes shorter (electronic shutters stop near 1/100000 s); below it a typo, and
# from 5e-324 s on v_blur = blur x GSD / shutter is inf: a request accepted, then unplannable.
MIN_SHUTTER_S = 1.0e-6


def _positive(value: float | None, field: str, unit: str, upper: float) -> None:
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SurveyError(field, f"must be a number, got {value!r}")
    if not math.isfinite(value):
        raise SurveyError(field, f"must be a finite number, got {value!r}")
    if value <= 0.0:
        raise SurveyError(field, f"must be > 0 {unit}, got {value!r}")
    if value > upper:
        raise SurveyError(field, f"must be <= {upper:g} {unit}, got {value!r}")


def check_shutter(shutter_s: float | None, field: str = "shutter_s") -> None:
    """Refuse a non-positive, non-finite, absurdly long or impossibly short exposure time."""
    _positive(shutter_s, field, "s", MAX_SHUTTER_S)
    if shutter_s is not None and shutter_s < MIN_SHUTTER_S:
        raise SurveyError(field, f"must be >= {MIN_SHUTTER_S:g} s, got {shutter_s!r}")


def check_blur(max_blur_px: float, field: str = "max_blur_px") -> None:
    if max_blur_px is None:
        raise SurveyError(field, "is required")
    _positive(max_blur_px, field, "px", 100.0)


class CameraFields(msgspec.Struct, frozen=True, kw_only=True):
    """What describes a camera, stated once: the survey's :class:`Camera` checks and uses
    these fields, and a request carries them as ``comms.messages.CameraSpec``, so the wire
    and the model cannot drift apart. Nothing is checked here (each user checks its own way).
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


class Camera(CameraFields, frozen=True, kw_only=True):
    """A nadir camera: give the sensor fields or the field-of-view ones (:meth:`from_fov`).

    ``shutter_s`` is the default exposure time used for ``v_blur`` when a request gives none
    (``None``: unknown, so no blur bound can be derived). For a thermal microbolometer it is
    the detector's thermal time constant, which smears the image just like an exposure.
    """

    name: str
    model: str = ""

    def __post_init__(self) -> None:
        for key in ("image_width_px", "image_height_px"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int):
                raise SurveyError(
                    f"camera.{key}", f"must be a whole number of pixels, got {value!r}"
                )
            if not 1 <= value <= MAX_IMAGE_PX:
                raise SurveyError(
                    f"camera.{key}", f"must be in [1, {MAX_IMAGE_PX}] px, got {value}"
                )
        sensor = (self.sensor_width_mm, self.sensor_height_mm, self.focal_length_mm)
        fov = (self.hfov_deg, self.vfov_deg)
        has_sensor = any(v is not None for v in sensor)
        has_fov = any(v is not None for v in fov)
        if has_sensor and has_fov:
            raise SurveyError(
                "camera",
                "give either sensor_width_mm/sensor_height_mm/focal_length_mm or "
                "hfov_deg/vfov_deg, not both",
            )
        if not has_sensor and not has_fov:
            raise SurveyError(
                "camera",
                "needs sensor_width_mm, sensor_height_mm and focal_length_mm, "
                "or hfov_deg and vfov_deg",
            )
        if has_sensor:
            for key in ("sensor_width_mm", "sensor_height_mm", "focal_length_mm"):
                if getattr(self, key) is None:
                    raise SurveyError(
                        f"camera.{key}",
                        "missing (a sensor camera needs sensor_width_mm, sensor_height_mm "
                        "and focal_length_mm)",
                    )
            _positive(self.sensor_width_mm, "camera.sensor_width_mm", "mm", MAX_SENSOR_MM)
            _positive(self.sensor_height_mm, "camera.sensor_height_mm", "mm", MAX_SENSOR_MM)
            _positive(self.focal_length_mm, "camera.focal_length_mm", "mm", MAX_FOCAL_MM)
        else:
            for key in ("hfov_deg", "vfov_deg"):
                if getattr(self, key) is None:
                    raise SurveyError(
                        f"camera.{key}",
                        "missing (a field-of-view camera needs hfov_deg and vfov_deg)",
                    )
            _positive(self.hfov_deg, "camera.hfov_deg", "deg", MAX_FOV_DEG)
            _positive(self.vfov_deg, "camera.vfov_deg", "deg", MAX_FOV_DEG)
        check_shutter(self.shutter_s, "camera.shutter_s")

    @classmethod
    def from_fov(
        cls,
        name: str,
        *,
        hfov_deg: float,
        vfov_deg: float,
        image_width_px: int,
        image_height_px: int,
        shutter_s: float | None = None,
        model: str = "",
    ) -> Camera:
        return cls(
            name=name,
            image_width_px=image_width_px,
            image_height_px=image_height_px,
            hfov_deg=hfov_deg,
            vfov_deg=vfov_deg,
            shutter_s=shutter_s,
            model=model,
        )

    # -- ground extent per metre of altitude ---------------------------------------------
    @property
    def width_per_altitude(self) -> float:
        """Ground extent of the image width per metre of altitude (= 2 tan(hfov/2))."""
        if self.focal_length_mm is not None:
            assert self.sensor_width_mm is not None
            return self.sensor_width_mm / self.focal_length_mm
        assert self.hfov_deg is not None
        return 2.0 * math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def height_per_altitude(self) -> float:
        """Ground extent of the image height per metre of altitude.

        The smaller of the published vertical extent (sensor height or vfov) and the
        square-pixel extent (image_height * GSD, what QGroundControl uses): published sensor
        sizes are rounded, and overestimating the footprint would silently lose overlap.
        """
        if self.focal_length_mm is not None:
            assert self.sensor_height_mm is not None
            published = self.sensor_height_mm / self.focal_length_mm
        else:
            assert self.vfov_deg is not None
            published = 2.0 * math.tan(math.radians(self.vfov_deg) / 2.0)
        square_pixels = self.width_per_altitude * self.image_height_px / self.image_width_px
        return min(published, square_pixels)

    @property
    def horizontal_fov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.width_per_altitude / 2.0))

    @property
    def vertical_fov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.height_per_altitude / 2.0))

    # -- the survey formulas ---------------------------------------------------------------
    def gsd(self, altitude_m: float) -> float:
        """Ground sample distance (m/px) at ``altitude_m`` above flat ground."""
        _positive(altitude_m, "altitude_m", "m", 1.0e5)
        return altitude_m * self.width_per_altitude / self.image_width_px

    def altitude_for_gsd(self, gsd_m: float) -> float:
        """The altitude (m) at which the image has ground sample distance ``gsd_m``."""
        _positive(gsd_m, "gsd_m", "m/px", 100.0)
        return gsd_m * self.image_width_px / self.width_per_altitude

    def footprint(self, altitude_m: float) -> tuple[float, float]:
        """Ground footprint (width, height) in metres along the image axes."""
        _positive(altitude_m, "altitude_m", "m", 1.0e5)
        return altitude_m * self.width_per_altitude, altitude_m * self.height_per_altitude

    def describe(self) -> str:
        if self.focal_length_mm is not None:
            optics = (
                f"sensor {self.sensor_width_mm:g} x {self.sensor_height_mm:g} mm, "
                f"f {self.focal_length_mm:g} mm"
            )
        else:
            optics = f"FOV {self.hfov_deg:g} x {self.vfov_deg:g} deg"
        return f"{self.name} ({optics}, {self.image_width_px} x {self.image_height_px} px)"


def v_blur(gsd_m: float, max_blur_px: float, shutter_s: float) -> float:
    """Largest speed (m/s) at which an exposure smears at most ``max_blur_px`` pixels.

    The paper's ``v_blur = rho / (G_x * T_s)`` with ``G_x = 1 / GSD`` pixels per metre.
    """
    _positive(gsd_m, "gsd_m", "m/px", 100.0)
    check_blur(max_blur_px)
    if shutter_s is None:
        raise SurveyError("shutter_s", "is required to bound the motion blur")
    check_shutter(shutter_s)
    g_x = 1.0 / gsd_m
    return max_blur_px / (g_x * shutter_s)
