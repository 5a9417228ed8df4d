"""Request + config + camera library + home -> the survey grid, checked all the way."""

from __future__ import annotations

import math
from collections.abc import Mapping

import msgspec
import numpy as np
import pymap3d
import pytest

from onboard.cameras import load_camera_library
from onboard.comms.messages import CameraSpec, RequestLimits, SurveyRequest
from onboard.config import Config, config_from_dict
from onboard.mission.request import RequestError, decode_request, task_for_request
from onboard.survey.camera import Camera
from onboard.survey.coverage import SurveyGrid
from onboard.tasking import resolve_camera

CAMERAS = load_camera_library()
CONFIG = Config()
HOME = (47.397742, 8.545594, 488.0)
RECT = [(20.0, -60.0), (140.0, -60.0), (140.0, 20.0), (20.0, 20.0)]


def _request(**kwargs: object) -> SurveyRequest:
    fields: dict[str, object] = {"area_ned": RECT, "gsd_m": 0.02}
    fields.update(kwargs)
    return SurveyRequest(**fields)  # type: ignore[arg-type]


def grid_for_request(
    request: SurveyRequest,
    config: Config,
    cameras: Mapping[str, Camera],
    home_lla: tuple[float, float, float] | None = None,
) -> SurveyGrid:
    return task_for_request(request, config, cameras, home_lla).grid


def _refused(
    request: SurveyRequest,
    field: str,
    match: str | None = None,
    config: Config = CONFIG,
    home: tuple[float, float, float] | None = None,
) -> RequestError:
    with pytest.raises(RequestError, match=match) as caught:
        task_for_request(request, config, CAMERAS, home)
    assert caught.value.field == field, caught.value
    return caught.value


def test_demo_request_uses_config_defaults() -> None:
    task = task_for_request(_request(), CONFIG, CAMERAS)
    grid = task.grid
    # default camera dji-mavic3e-wide: H = 0.02 * 12.29 * 5280 / 17.3 = 75.0187 m
    assert task.camera.name == "dji-mavic3e-wide"
    assert grid.altitude_m == pytest.approx(75.0187, rel=1e-5)
    assert grid.gsd_m == pytest.approx(0.02)
    assert (grid.overlap_front, grid.overlap_side) == (0.75, 0.65)
    # v_blur = 1 px * 0.02 m / 0.001 s = 20 m/s (config max_blur_px = 1, camera 1/1000 s)
    assert grid.v_blur == pytest.approx(20.0)
    assert task.limits.u_max == CONFIG.limits.u_max and task.limits.v_max == CONFIG.limits.v_max
    assert task.limits.v_blur == grid.v_blur
    assert np.allclose(grid.viewpoints[:, 2], -grid.altitude_m)
    assert grid_for_request(_request(), CONFIG, CAMERAS).n_viewpoints == grid.n_viewpoints


def test_request_values_override_defaults() -> None:
    task = task_for_request(
        _request(
            camera="gopro-hero8-wide",
            gsd_m=None,
            altitude_m=10.0,
            overlap_front=0.5,
            overlap_side=0.5,
            shutter_s=0.0005,
            max_blur_px=2.0,
            sweep_angle_deg=270.0,
            limits=RequestLimits(u_max=10.5, v_max=8.0),
        ),
        CONFIG,
        CAMERAS,
    )
    grid = task.grid
    assert grid.altitude_m == 10.0 and grid.overlap_front == 0.5
    assert grid.sweep_angle_deg == pytest.approx(90.0)  # 270 deg is the same lanes
    # v_blur = 2 px * 0.0047448 m / 0.0005 s = 18.98 m/s
    assert grid.v_blur == pytest.approx(2 * 0.0047448 / 0.0005, rel=1e-4)
    assert (task.limits.u_max, task.limits.v_max) == (10.5, 8.0)


def test_camera_spec_in_request() -> None:
    sensor = CameraSpec(
        name="rx",
        image_width_px=7952,
        image_height_px=5304,
        sensor_width_mm=35.9,
        sensor_height_mm=24.0,
        focal_length_mm=35.0,
        shutter_s=0.0005,
    )
    camera = resolve_camera(sensor, CONFIG, CAMERAS)
    assert camera.gsd(100.0) == pytest.approx(35.9 * 100 / (35.0 * 7952))
    fov = CameraSpec(image_width_px=640, image_height_px=512, hfov_deg=45.0, vfov_deg=37.0)
    grid = grid_for_request(_request(camera=fov, gsd_m=None, altitude_m=60.0), CONFIG, CAMERAS)
    assert grid.v_blur is None  # no shutter anywhere: no blur bound
    err = _refused(
        _request(
            camera=CameraSpec(
                image_width_px=640,
                image_height_px=512,
                sensor_width_mm=10.0,
                sensor_height_mm=8.0,
                focal_length_mm=0.0,
            )
        ),
        "camera.focal_length_mm",
    )
    assert "must be > 0" in err.message
    _refused(
        _request(camera=CameraSpec(image_width_px=640, image_height_px=512, hfov_deg=45.0)),
        "camera",
        "or hfov_deg and vfov_deg",
    )


def test_unknown_camera_refused() -> None:
    _refused(_request(camera="hasselblad-x9"), "camera", "unknown camera 'hasselblad-x9'")
    bad_default = config_from_dict({"survey": {"camera": "not-in-library"}})
    _refused(_request(), "camera", "survey.camera", config=bad_default)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"shutter_s": 0.0}, "shutter_s"),
        ({"shutter_s": -0.001}, "shutter_s"),
        ({"overlap_front": 0.99}, "overlap_front"),
        ({"overlap_side": -0.1}, "overlap_side"),
        ({"max_blur_px": 0.0}, "max_blur_px"),
        ({"sweep_angle_deg": math.inf}, "sweep_angle_deg"),
        ({"gsd_m": 0.0}, "gsd_m"),
        ({"gsd_m": math.nan}, "gsd_m"),
        ({"gsd_m": None}, "gsd_m"),
        ({"altitude_m": 50.0}, "gsd_m"),
        ({"gsd_m": None, "altitude_m": 150.0}, "altitude_m"),
        ({"gsd_m": None, "altitude_m": 2.0}, "altitude_m"),
        ({"limits": RequestLimits(u_max=17.0)}, "limits.u_max"),
        ({"limits": RequestLimits(u_max=9.0)}, "limits.u_max"),
        ({"limits": RequestLimits(v_max=12.0)}, "limits.v_max"),
        ({"limits": RequestLimits(v_max=0.0)}, "limits.v_max"),
        ({"area_ned": [(0.0, 0.0), (10.0, 0.0)]}, "area_ned"),
        ({"area_ned": [(0.0, 0.0), (10.0, 10.0), (10.0, 0.0), (0.0, 10.0)]}, "area_ned"),
        ({"area_ned": None}, "area"),
        ({"area": [(47.0, 8.0), (47.1, 8.0), (47.1, 8.1)]}, "area"),
        ({"holes": [[(47.0, 8.0), (47.1, 8.0), (47.1, 8.1)]]}, "holes"),
    ],
)
def test_bad_request_refused(kwargs: dict[str, object], field: str) -> None:
    _refused(_request(**kwargs), field)


def test_gsd_above_ceiling_names_gsd() -> None:
    # 0.04 m/px with the default camera needs 0.04 * 12.29 * 5280 / 17.3 = 150.04 m > 120 m
    err = _refused(_request(gsd_m=0.04), "gsd_m", "150.0 m altitude, above the ceiling of 120 m")
    assert "geofence.max_altitude_m" in err.message


def test_area_above_configured_maximum() -> None:
    small = config_from_dict({"survey": {"max_area_m2": 5000.0}})
    _refused(_request(), "area_ned", "survey.max_area_m2", config=small)


def test_viewpoints_beyond_geofence_refused() -> None:
    fence = config_from_dict({"geofence": {"max_distance_m": 150.0}})
    _refused(
        _request(area_ned=[(100.0, 0.0), (200.0, 0.0), (200.0, 50.0), (100.0, 50.0)]),
        "area_ned",
        "beyond geofence.max_distance_m = 150 m",
        config=fence,
    )
    # a vertex no picture inside the fence could ever see is refused before gridding
    _refused(
        _request(area_ned=[(5000.0, 0.0), (5100.0, 0.0), (5100.0, 50.0)]),
        "area_ned",
        "no picture within geofence.max_distance_m",
    )


def _rect_latlon(home: tuple[float, float, float]) -> list[tuple[float, float]]:
    lat, lon, _ = pymap3d.ned2geodetic(
        np.array([p[0] for p in RECT]), np.array([p[1] for p in RECT]), np.zeros(4), *home
    )
    return list(zip(lat.tolist(), lon.tolist(), strict=True))


def test_wgs84_area_matches_local_area() -> None:
    local = grid_for_request(_request(), CONFIG, CAMERAS)
    area = _rect_latlon(HOME)
    about_request_home = task_for_request(
        _request(area_ned=None, area=area, home=HOME), CONFIG, CAMERAS
    )
    assert about_request_home.home == HOME
    assert np.allclose(about_request_home.grid.viewpoints, local.viewpoints, atol=1e-3)
    about_vehicle_home = grid_for_request(
        _request(area_ned=None, area=area), CONFIG, CAMERAS, home_lla=HOME
    )
    assert np.allclose(about_vehicle_home.viewpoints, local.viewpoints, atol=1e-3)
    _refused(_request(area_ned=None, area=area), "home", "needs a home point")


def test_vehicle_home_wins_for_wgs84_area() -> None:
    # The vehicle took off 100 m north of the request's home: the same ground area is 100 m
    # further south in the vehicle's NED frame.
    lat, lon, _ = pymap3d.ned2geodetic(100.0, 0.0, 0.0, *HOME)
    vehicle_home = (float(lat), float(lon), HOME[2])
    area = _rect_latlon(HOME)
    moved = task_for_request(
        _request(area_ned=None, area=area, home=HOME, sweep_angle_deg=0.0),
        CONFIG,
        CAMERAS,
        vehicle_home,
    )
    assert moved.home == vehicle_home
    assert np.allclose(
        np.asarray(moved.grid.area.exterior.coords)[:, 0].min(), 20.0 - 100.0, atol=0.01
    )
    # a local area drawn about the request's home is moved into the vehicle's frame too
    local = task_for_request(
        _request(home=HOME, sweep_angle_deg=0.0), CONFIG, CAMERAS, vehicle_home
    )
    assert np.allclose(local.grid.viewpoints, moved.grid.viewpoints, atol=0.01)


def test_decode_request_names_the_field() -> None:
    with pytest.raises(RequestError) as caught:
        decode_request(b'{"area_ned": [[0,0],[1,0],[1,1]], "gsd_m": "fine"}')
    assert (caught.value.code, caught.value.field) == ("malformed", "gsd_m")
    with pytest.raises(RequestError) as caught:
        decode_request(b'{"area_ned": [[0,0],[1,0],[1,1]], "gsd": 0.02}')
    assert caught.value.field == "gsd" and "unknown field" in caught.value.message
    with pytest.raises(RequestError) as caught:
        decode_request(b'{"camera": {"hfov_deg": 80, "vfov_deg": 60}}')
    assert caught.value.field == "camera.image_width_px"
    with pytest.raises(RequestError) as caught:
        decode_request(b'{"area_ned": [[0,0],[1,0]')
    assert caught.value.field is None and "not JSON" in caught.value.message
    request = decode_request(msgspec.json.encode(_request()))
    assert request.gsd_m == 0.02


def test_a_survey_no_full_battery_can_fly_is_refused_at_once() -> None:
    """1 km x 1 km at 80 m is 1080 viewpoints on 24 lanes, 22.9 km of path: at 14.1 m/s at
    most (10 m/s a side), 1618 s against the 1125 s a full battery gives (1500 s, 25 %
    reserve). It was accepted, planned for a minute (killed at the time limit, or answered
    with a 57-minute plan) and refused only at preflight."""
    km2 = [(0.0, -500.0), (1000.0, -500.0), (1000.0, 500.0), (0.0, 500.0)]
    request = _request(area_ned=km2, gsd_m=None, altitude_m=80.0)
    error = _refused(request, "area_ned", "more than a full battery gives")
    assert error.code == "invalid"
    assert "1618 s of flight" in error.message and "battery.endurance_s" in error.message
    # a battery that could: the same survey is admitted, its grid as before
    long_battery = config_from_dict({"battery": {"endurance_s": 3000.0}})
    assert task_for_request(request, long_battery, CAMERAS).grid.n_viewpoints == 1080
    # a request's lower speed limit lengthens the least time: refused on the long battery too
    slow = msgspec.structs.replace(request, limits=RequestLimits(v_max=4.0))
    _refused(slow, "area_ned", "at 5.7 m/s at most", config=long_battery)


def test_lanes_no_full_battery_can_fly_at_the_blur_speed_are_refused_at_once() -> None:
    """With planner.speed_cap the lanes fly at passage_speed_target x v_blur: the demo's
    area at max_blur_px 0.001 (v_blur 0.01 m/s) was accepted, planned as a 29 728 s flight
    whose prediction ran past the worker's 60 s, and failed as "planner exceeded its time
    limit" without a word of why."""
    tiny = _request(max_blur_px=0.001, shutter_s=0.001)
    task = task_for_request(_request(shutter_s=0.001), CONFIG, CAMERAS)
    assert task.grid.v_blur is not None
    error = _refused(tiny, "area_ned", "km of lanes at")
    assert "planner.passage_speed_target x v_blur" in error.message
    assert "allow more blur (max_blur_px)" in error.message
    # without the cap the lanes are not held at v_blur: only the path bound applies
    uncapped = config_from_dict({"planner": {"speed_cap": False}})
    assert task_for_request(tiny, uncapped, CAMERAS).grid.n_viewpoints == task.grid.n_viewpoints
