"""Camera model against hand-computed values (the arithmetic is written out)."""

from __future__ import annotations

import math

import pytest

from onboard.cameras import load_camera_library
from onboard.config import ConfigError
from onboard.survey.camera import Camera, v_blur
from onboard.survey.errors import SurveyError

MAVIC3E = Camera(
    name="dji-mavic3e-wide",
    sensor_width_mm=17.3,
    sensor_height_mm=13.0,
    focal_length_mm=12.29,
    image_width_px=5280,
    image_height_px=3956,
    shutter_s=1 / 1000,
)
GOPRO = Camera.from_fov(
    "gopro-hero8-wide", hfov_deg=87.0, vfov_deg=71.0, image_width_px=4000, image_height_px=3000
)


def test_gsd_from_sensor_by_hand() -> None:
    # GSD = sensor_width * H / (focal * image_width) = 17.3 * 60 / (12.29 * 5280)
    #     = 1038 / 64891.2 = 0.01599601 m/px
    assert MAVIC3E.gsd(60.0) == pytest.approx(0.01599601, rel=1e-6)


def test_altitude_for_gsd_by_hand() -> None:
    # H = GSD * focal * image_width / sensor_width = 0.02 * 12.29 * 5280 / 17.3
    #   = 1297.824 / 17.3 = 75.01873 m
    assert MAVIC3E.altitude_for_gsd(0.02) == pytest.approx(75.01873, rel=1e-6)
    assert MAVIC3E.gsd(MAVIC3E.altitude_for_gsd(0.0137)) == pytest.approx(0.0137, rel=1e-12)


def test_footprint_from_sensor_by_hand() -> None:
    # width = H * sensor_width / focal = 75 * 17.3 / 12.29 = 105.5736 m
    # height: sensor 75 * 13.0 / 12.29 = 79.3328 m, square pixels 75 * 17.3 / 12.29 * 3956 / 5280
    #   = 105.5736 * 0.7492424 = 79.1002 m; the smaller (square-pixel) one is used
    width, height = MAVIC3E.footprint(75.0)
    assert width == pytest.approx(105.5736, rel=1e-6)
    assert height == pytest.approx(79.1002, rel=1e-5)


def test_gopro_fov_camera_by_hand() -> None:
    # width = 2 H tan(87/2 deg) = 2 * 10 * tan(43.5 deg) = 20 * 0.9489646 = 18.979292 m
    # GSD = 18.979292 / 4000 = 0.0047448 m/px
    # height = 2 * 10 * tan(35.5 deg) = 20 * 0.7133239 = 14.266478 m, square pixels
    #   18.979292 * 3000 / 4000 = 14.234469 m -> 14.234469 m
    width, height = GOPRO.footprint(10.0)
    assert width == pytest.approx(18.979292, rel=1e-6)
    assert GOPRO.gsd(10.0) == pytest.approx(0.0047448, rel=1e-4)
    assert height == pytest.approx(14.234469, rel=1e-6)
    assert GOPRO.horizontal_fov_deg == pytest.approx(87.0)


def test_v_blur_by_hand() -> None:
    # v_blur = rho / (G_x * T_s), G_x = 1 / GSD
    # GSD 2 cm, rho 1 px, T_s 1/1000 s: G_x = 50 px/m, v_blur = 1 / (50 * 0.001) = 20 m/s
    assert v_blur(0.02, 1.0, 0.001) == pytest.approx(20.0)
    # GoPro at 10 m (GSD 0.0047448), rho 1.7 px, 1/1000 s: 1.7 * 0.0047448 / 0.001 = 8.066 m/s,
    # the paper's v_blur of about 8 m/s
    assert v_blur(GOPRO.gsd(10.0), 1.7, 0.001) == pytest.approx(8.066, rel=1e-3)
    # thermal: GSD 0.13077 m (FLIR 640, 13 mm, 100 m), 12 ms, 0.5 px: 0.5 * 0.13077 / 0.012
    assert v_blur(0.13077, 0.5, 0.012) == pytest.approx(5.4488, rel=1e-4)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"focal_length_mm": 0.0}, "camera.focal_length_mm"),
        ({"focal_length_mm": -12.0}, "camera.focal_length_mm"),
        ({"focal_length_mm": math.nan}, "camera.focal_length_mm"),
        ({"sensor_width_mm": math.inf}, "camera.sensor_width_mm"),
        ({"sensor_height_mm": None}, "camera.sensor_height_mm"),
        ({"shutter_s": 0.0}, "camera.shutter_s"),
        ({"shutter_s": -0.001}, "camera.shutter_s"),
        ({"image_width_px": 0}, "camera.image_width_px"),
        ({"image_height_px": 3000.5}, "camera.image_height_px"),
        ({"hfov_deg": 80.0}, "camera"),
    ],
)
def test_bad_camera_refused_naming_the_field(kwargs: dict[str, object], field: str) -> None:
    spec: dict[str, object] = dict(
        name="x",
        sensor_width_mm=17.3,
        sensor_height_mm=13.0,
        focal_length_mm=12.29,
        image_width_px=5280,
        image_height_px=3956,
        shutter_s=0.001,
    )
    spec.update(kwargs)
    with pytest.raises(SurveyError) as caught:
        Camera(**spec)  # type: ignore[arg-type]
    assert caught.value.field == field


@pytest.mark.parametrize("hfov", [0.0, -10.0, 180.0, math.nan])
def test_bad_fov_refused(hfov: float) -> None:
    with pytest.raises(SurveyError) as caught:
        Camera.from_fov("x", hfov_deg=hfov, vfov_deg=60.0, image_width_px=640, image_height_px=512)
    assert caught.value.field == "camera.hfov_deg"


def test_no_optics_refused() -> None:
    with pytest.raises(SurveyError, match="needs sensor_width_mm") as caught:
        Camera(name="x", image_width_px=640, image_height_px=512)
    assert caught.value.field == "camera"


@pytest.mark.parametrize(
    ("gsd", "blur", "shutter", "field"),
    [
        (0.02, 1.0, 0.0, "shutter_s"),
        (0.02, 1.0, -1.0, "shutter_s"),
        (0.02, 1.0, None, "shutter_s"),
        (0.02, 0.0, 0.001, "max_blur_px"),
        (0.0, 1.0, 0.001, "gsd_m"),
    ],
)
def test_v_blur_refuses_bad_input(
    gsd: float, blur: float, shutter: float | None, field: str
) -> None:
    with pytest.raises(SurveyError) as caught:
        v_blur(gsd, blur, shutter)  # type: ignore[arg-type]
    assert caught.value.field == field


def test_library_has_the_required_real_cameras() -> None:
    library = load_camera_library()
    assert len(library) >= 5
    m3e = library["dji-mavic3e-wide"]
    assert (m3e.sensor_width_mm, m3e.sensor_height_mm, m3e.focal_length_mm) == (17.3, 13.0, 12.29)
    assert (m3e.image_width_px, m3e.image_height_px) == (5280, 3956)
    gopro = library["gopro-hero8-wide"]
    assert (gopro.hfov_deg, gopro.vfov_deg) == (87.0, 71.0)
    assert (gopro.image_width_px, gopro.image_height_px) == (4000, 3000)
    for camera in library.values():
        assert camera.shutter_s is not None and 0.0 < camera.shutter_s <= 0.02, camera.name
        assert camera.model, camera.name
    thermal = [c for c in library.values() if c.image_width_px == 640]
    assert thermal, "a thermal camera belongs in the library"


def test_library_error_names_camera_and_key(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "cameras.toml"
    path.write_text(
        "[good]\nhfov_deg = 80.0\nvfov_deg = 60.0\nimage_width_px = 640\n"
        "image_height_px = 480\n\n[bad-cam]\nsensor_width_mm = 10.0\n"
        "sensor_height_mm = 8.0\nfocal_length_mm = -5.0\nimage_width_px = 640\n"
        "image_height_px = 512\n"
    )
    with pytest.raises(ConfigError, match=r"bad-cam\.focal_length_mm: must be > 0"):
        load_camera_library(path)
    path.write_text(
        "[typo]\nhfov_deg = 80.0\nvfov_deg = 60.0\nimage_width_px = 640\n"
        "image_height_px = 480\nshuter_s = 0.001\n"
    )
    with pytest.raises(ConfigError, match=r"typo\.shuter_s: unknown key"):
        load_camera_library(path)
    path.write_text("[nofov]\nimage_width_px = 640\nimage_height_px = 480\n")
    with pytest.raises(ConfigError, match=r"nofov: needs sensor_width_mm"):
        load_camera_library(path)
    with pytest.raises(ConfigError, match="no such camera library"):
        load_camera_library(tmp_path / "missing.toml")
