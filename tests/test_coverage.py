"""Coverage: every point of the area is photographed, with at least the requested overlap.

The checks below recompute everything from the viewpoints alone (lane direction from
consecutive viewpoints, footprint from the camera), so they do not trust the grid's own
bookkeeping.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import shapely
from hypothesis import assume, given
from hypothesis import strategies as st
from shapely.geometry import MultiPoint, Polygon

from onboard.survey.camera import Camera
from onboard.survey.coverage import SurveyGrid, area_polygon, survey_grid
from onboard.survey.errors import SurveyError

GOPRO = Camera.from_fov(
    "gopro-hero8-wide",
    hfov_deg=87.0,
    vfov_deg=71.0,
    image_width_px=4000,
    image_height_px=3000,
    shutter_s=0.001,
)
MAVIC3E = Camera(
    name="dji-mavic3e-wide",
    sensor_width_mm=17.3,
    sensor_height_mm=13.0,
    focal_length_mm=12.29,
    image_width_px=5280,
    image_height_px=3956,
    shutter_s=0.001,
)
TOL = 1e-6  # metres: a sample exactly on a footprint edge counts as seen


def _lane_frame(grid: SurveyGrid) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors along and across the lanes, measured from the viewpoints themselves."""
    vp = grid.viewpoints[:, :2]
    same = grid.lane_index[1:] == grid.lane_index[:-1]
    steps = np.diff(vp, axis=0)[same]
    if len(steps):
        along = steps[np.argmax(np.hypot(steps[:, 0], steps[:, 1]))]
        along = along / np.linalg.norm(along)
    else:  # one image per lane: fall back on the reported heading
        a = math.radians(grid.sweep_angle_deg)
        along = np.array([math.cos(a), math.sin(a)])
    return along, np.array([-along[1], along[0]])


def _samples(area: Polygon, step: float) -> np.ndarray:
    n0, e0, n1, e1 = area.bounds
    n, e = np.meshgrid(np.arange(n0, n1 + step, step), np.arange(e0, e1 + step, step))
    n, e = n.ravel(), e.ravel()
    inside = shapely.intersects_xy(area, n, e)
    return np.column_stack([n[inside], e[inside]])


def assert_full_coverage(grid: SurveyGrid, camera: Camera, step: float = 0.5) -> int:
    width, height = camera.footprint(grid.altitude_m)
    across, along_len = (width, height) if grid.landscape else (height, width)
    along, across_dir = _lane_frame(grid)
    points = _samples(grid.area, step)
    assert len(points) > 0
    vp = grid.viewpoints[:, :2]
    seen = np.zeros(len(points), dtype=bool)
    for chunk in np.array_split(np.arange(len(points)), max(1, len(points) // 4000)):
        rel = points[chunk, None, :] - vp[None, :, :]
        du = np.abs(rel @ along)
        dw = np.abs(rel @ across_dir)
        seen[chunk] = ((du <= along_len / 2 + TOL) & (dw <= across / 2 + TOL)).any(axis=1)
    missed = points[~seen]
    assert not len(missed), f"{len(missed)} area points never photographed, e.g. {missed[:3]}"
    return len(points)


def assert_overlaps(grid: SurveyGrid, camera: Camera) -> None:
    width, height = camera.footprint(grid.altitude_m)
    across, along_len = (width, height) if grid.landscape else (height, width)
    _, across_dir = _lane_frame(grid)
    vp = grid.viewpoints[:, :2]
    same = grid.lane_index[1:] == grid.lane_index[:-1]
    gaps = np.hypot(*np.diff(vp, axis=0)[same].T)
    if len(gaps):
        front = 1.0 - gaps / along_len
        assert front.min() >= grid.overlap_front - 1e-6, front.min()
    # Lanes: distinct across-track offsets, neighbours compared.
    w = np.unique(np.round(vp @ across_dir, 6))
    if len(w) > 1:
        side = 1.0 - np.diff(w) / across
        assert side.min() >= grid.overlap_side - 1e-6, side.min()
    # The images of one lane never wander sideways.
    for lane in np.unique(grid.lane_index):
        offsets = vp[grid.lane_index == lane] @ across_dir
        assert np.ptp(offsets) < 1e-6


def _rectangle(n0: float, e0: float, length_n: float, width_e: float) -> list[tuple[float, float]]:
    return [(n0, e0), (n0 + length_n, e0), (n0 + length_n, e0 + width_e), (n0, e0 + width_e)]


def _rotate(points: list[tuple[float, float]], degrees: float) -> list[tuple[float, float]]:
    a = math.radians(degrees)
    return [
        (n * math.cos(a) - e * math.sin(a), n * math.sin(a) + e * math.cos(a)) for n, e in points
    ]


def test_rectangle_full_coverage_and_overlap() -> None:
    area = area_polygon(_rectangle(5.0, -15.0, 40.0, 30.0))
    grid = survey_grid(area, GOPRO, altitude_m=10.0, overlap_front=0.5, overlap_side=0.5)
    assert assert_full_coverage(grid, GOPRO) > 4000
    assert_overlaps(grid, GOPRO)
    # lanes along the 40 m side (fewest lanes): 30 m across, 18.98 m footprint, 9.49 m spacing
    # -> ceil((30 - 18.98) / 9.49) + 1 = 3 lanes
    assert grid.sweep_angle_deg == pytest.approx(0.0)
    assert grid.n_lanes == 3
    assert np.all(grid.viewpoints[:, 2] == -10.0)


def test_rotated_rectangle() -> None:
    ring = _rotate(_rectangle(0.0, 0.0, 200.0, 60.0), 33.0)
    area = area_polygon(ring)
    grid = survey_grid(area, GOPRO, altitude_m=12.0, overlap_front=0.7, overlap_side=0.6)
    assert_full_coverage(grid, GOPRO)
    assert_overlaps(grid, GOPRO)
    # the long side (heading 33 deg) is the sweep direction chosen automatically
    assert grid.sweep_angle_deg == pytest.approx(33.0, abs=1e-6)
    assert grid.camera_yaw_deg == pytest.approx(33.0, abs=1e-6)


def test_l_shape() -> None:
    area = area_polygon([(0, 0), (100, 0), (100, 40), (40, 40), (40, 100), (0, 100)])
    for sweep in (None, 0.0, 45.0, 90.0, 117.0):
        grid = survey_grid(
            area,
            GOPRO,
            altitude_m=15.0,
            overlap_front=0.75,
            overlap_side=0.65,
            sweep_angle_deg=sweep,
        )
        assert_full_coverage(grid, GOPRO)
        assert_overlaps(grid, GOPRO)


def test_polygon_with_hole() -> None:
    area = area_polygon(_rectangle(0, 0, 120, 90), [_rectangle(30, 20, 60, 40)])
    grid = survey_grid(
        area, GOPRO, altitude_m=10.0, overlap_front=0.6, overlap_side=0.6, sweep_angle_deg=0.0
    )
    assert_full_coverage(grid, GOPRO)
    assert_overlaps(grid, GOPRO)
    # the 40 m wide hole splits the lanes that cross it: more passes than lanes
    lanes_across = len(np.unique(np.round(grid.viewpoints[:, 1], 6)))
    assert grid.n_lanes > lanes_across
    # and no viewpoint sits deep inside the hole (its images would see only the hole)
    deep_inside = _rectangle(30 + 7.2, 20 + 9.5, 60 - 14.4, 40 - 19.0)
    assert not shapely.contains_xy(
        Polygon(deep_inside), grid.viewpoints[:, 0], grid.viewpoints[:, 1]
    ).any()


def test_portrait_uses_the_image_height_across() -> None:
    area = area_polygon(_rectangle(0, 0, 80, 60))
    land = survey_grid(
        area, GOPRO, altitude_m=10.0, overlap_front=0.5, overlap_side=0.5, sweep_angle_deg=0.0
    )
    port = survey_grid(
        area,
        GOPRO,
        altitude_m=10.0,
        overlap_front=0.5,
        overlap_side=0.5,
        sweep_angle_deg=0.0,
        landscape=False,
    )
    width, height = GOPRO.footprint(10.0)
    assert land.lane_spacing_m == pytest.approx(width * 0.5)
    assert port.lane_spacing_m == pytest.approx(height * 0.5)
    assert port.camera_yaw_deg == pytest.approx(90.0)
    assert_full_coverage(port, GOPRO)
    assert_overlaps(port, GOPRO)


def test_concave_u_is_flown_cell_by_cell() -> None:
    """A U cut by every lane: each arm is finished before the other is started."""
    u_shape = [(0, 0), (100, 0), (100, 100), (0, 100), (0, 70), (70, 70), (70, 30), (0, 30)]
    area = area_polygon(u_shape)
    grid = survey_grid(
        area, GOPRO, altitude_m=10.0, overlap_front=0.5, overlap_side=0.5, sweep_angle_deg=90.0
    )
    assert_full_coverage(grid, GOPRO)
    assert_overlaps(grid, GOPRO)
    in_west_arm = (grid.viewpoints[:, 1] < 35) & (grid.viewpoints[:, 0] < 60)
    in_east_arm = (grid.viewpoints[:, 1] > 65) & (grid.viewpoints[:, 0] < 60)
    west, east = np.flatnonzero(in_west_arm), np.flatnonzero(in_east_arm)
    # one contiguous block of the flying order per arm
    assert np.all(np.diff(west) == 1) and np.all(np.diff(east) == 1)
    # starts at the lane end nearest home, (0, 0)
    assert np.hypot(*grid.viewpoints[0, :2]) < 15.0


def test_first_viewpoint_is_nearest_corner_to_home() -> None:
    area = area_polygon(_rectangle(200, 300, 100, 100))
    near_far_corner = survey_grid(
        area, GOPRO, altitude_m=10.0, overlap_front=0.5, overlap_side=0.5, start_ne=(320.0, 420.0)
    )
    assert near_far_corner.viewpoints[0, 0] > 280 and near_far_corner.viewpoints[0, 1] > 380
    near_origin = survey_grid(area, GOPRO, altitude_m=10.0, overlap_front=0.5, overlap_side=0.5)
    assert near_origin.viewpoints[0, 0] < 220 and near_origin.viewpoints[0, 1] < 320


def test_boustrophedon_alternates() -> None:
    area = area_polygon(_rectangle(0, 0, 100, 60))
    grid = survey_grid(
        area, GOPRO, altitude_m=10.0, overlap_front=0.5, overlap_side=0.5, sweep_angle_deg=0.0
    )
    directions = []
    for lane in range(grid.n_lanes):
        north = grid.viewpoints[grid.lane_index == lane, 0]
        directions.append(np.sign(north[-1] - north[0]))
    assert all(a == -b for a, b in itertools.pairwise(directions))
    # consecutive lanes are neighbours across the track
    lane_e = [grid.viewpoints[grid.lane_index == k, 1][0] for k in range(grid.n_lanes)]
    assert np.allclose(np.abs(np.diff(lane_e)), grid.lane_spacing_m)


def test_tiny_area_is_one_picture() -> None:
    area = area_polygon(_rectangle(10, 10, 3, 2))
    grid = survey_grid(area, MAVIC3E, altitude_m=50.0, overlap_front=0.8, overlap_side=0.7)
    assert grid.n_viewpoints == 1
    assert grid.viewpoints[0, :2] == pytest.approx([11.5, 11.0])
    assert_full_coverage(grid, MAVIC3E, step=0.1)


def test_square_kilometre_grid_size() -> None:
    # 1 km x 1 km at 80 m, 80 % front / 70 % side, default camera: footprint 112.61 x 84.37 m,
    # lane spacing 33.78 m, trigger spacing 16.87 m -> ceil((1000 - 112.61) / 33.78) + 1 = 28
    # lanes, ceil((1000 - 84.37) / 16.87) + 1 = 56 images each = 1568 viewpoints.
    area = area_polygon(_rectangle(0, 0, 1000, 1000))
    grid = survey_grid(area, MAVIC3E, altitude_m=80.0, overlap_front=0.8, overlap_side=0.7)
    assert grid.n_lanes == 28
    assert grid.n_viewpoints == 28 * 56
    assert_full_coverage(grid, MAVIC3E, step=10.0)  # speed: bench/bench_survey_grid.py
    assert_overlaps(grid, MAVIC3E)


# -- refusals ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("ring", "message"),
    [
        ([(0, 0), (10, 0)], "at least 3 distinct vertices"),
        ([(0, 0), (10, 0), (0, 0)], "at least 3 distinct vertices"),
        ([(0, 0), (10, 0), (20, 0)], "zero area"),
        ([(0, 0), (10, 10), (10, 0), (0, 10)], "not a simple polygon: Self-intersection"),
        ([(0, 0), (10, 0), (math.nan, 10)], "vertex 2 is not finite"),
        ([(0, 0), (math.inf, 0), (10, 10)], "vertex 1 is not finite"),
        ([(0, 0, 1), (10, 0, 1), (10, 10, 1)], "pairs"),
        ("not a ring", "pairs"),
    ],
)
def test_bad_area_refused(ring: object, message: str) -> None:
    with pytest.raises(SurveyError, match=message) as caught:
        area_polygon(ring, field="area_ned")  # type: ignore[arg-type]
    assert caught.value.field == "area_ned"


def test_bad_holes_refused() -> None:
    shell = _rectangle(0, 0, 100, 100)
    with pytest.raises(SurveyError, match="must lie inside") as caught:
        area_polygon(shell, [_rectangle(90, 90, 20, 20)])
    assert caught.value.field == "holes_ned[0]"
    with pytest.raises(SurveyError, match="Self-intersection") as caught:
        area_polygon(shell, [[(10, 10), (20, 20), (20, 10), (10, 20)]])
    assert caught.value.field == "holes_ned[0]"
    with pytest.raises(SurveyError, match="overlap") as caught:
        area_polygon(shell, [_rectangle(10, 10, 30, 30), _rectangle(20, 20, 30, 30)])
    assert caught.value.field == "holes_ned"


def test_area_above_maximum_refused() -> None:
    with pytest.raises(SurveyError, match=r"4\.410 km\^2, above the maximum of 4\.000") as caught:
        area_polygon(_rectangle(0, 0, 2100, 2100), max_area_m2=4.0e6)
    assert caught.value.field == "area_ned"
    assert area_polygon(_rectangle(0, 0, 2000, 2000), max_area_m2=4.0e6).area == 4.0e6


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("overlap_front", -0.01),
        ("overlap_front", 0.96),
        ("overlap_side", 1.0),
        ("overlap_side", math.nan),
        ("overlap_front", math.inf),
    ],
)
def test_bad_overlap_refused(key: str, value: float) -> None:
    area = area_polygon(_rectangle(0, 0, 50, 50))
    kwargs = {"overlap_front": 0.7, "overlap_side": 0.6, key: value}
    with pytest.raises(SurveyError, match=r"\[0, 0\.95\]") as caught:
        survey_grid(area, GOPRO, altitude_m=10.0, **kwargs)  # type: ignore[arg-type]
    assert caught.value.field == key


def test_overlap_limits_accepted() -> None:
    area = area_polygon(_rectangle(0, 0, 30, 30))
    for overlap in (0.0, 0.95):
        grid = survey_grid(
            area, GOPRO, altitude_m=10.0, overlap_front=overlap, overlap_side=overlap
        )
        assert_full_coverage(grid, GOPRO)
        assert_overlaps(grid, GOPRO)


def test_bad_shutter_and_sweep_refused() -> None:
    area = area_polygon(_rectangle(0, 0, 50, 50))
    with pytest.raises(SurveyError) as caught:
        survey_grid(
            area, GOPRO, altitude_m=10.0, overlap_front=0.5, overlap_side=0.5, shutter_s=0.0
        )
    assert caught.value.field == "shutter_s"
    with pytest.raises(SurveyError) as caught:
        survey_grid(
            area,
            GOPRO,
            altitude_m=10.0,
            overlap_front=0.5,
            overlap_side=0.5,
            sweep_angle_deg=math.nan,
        )
    assert caught.value.field == "sweep_angle_deg"


def test_too_many_viewpoints_refused() -> None:
    area = area_polygon(_rectangle(0, 0, 2000, 2000))
    with pytest.raises(SurveyError, match="viewpoints, more than the limit") as caught:
        survey_grid(area, GOPRO, altitude_m=5.0, overlap_front=0.9, overlap_side=0.9)
    assert caught.value.field == "area_ned"


def test_no_shutter_means_no_v_blur() -> None:
    camera = Camera.from_fov(
        "nofast", hfov_deg=60, vfov_deg=45, image_width_px=640, image_height_px=480
    )
    grid = survey_grid(
        area_polygon(_rectangle(0, 0, 30, 30)),
        camera,
        altitude_m=20.0,
        overlap_front=0.5,
        overlap_side=0.5,
    )
    assert grid.v_blur is None
    with_shutter = survey_grid(
        grid.area,
        camera,
        altitude_m=20.0,
        overlap_front=0.5,
        overlap_side=0.5,
        shutter_s=0.002,
        max_blur_px=2.0,
    )
    # GSD = 20 * 2 tan(30 deg) / 640 = 0.036084 m; v_blur = 2 * 0.036084 / 0.002 = 36.08 m/s
    assert with_shutter.v_blur == pytest.approx(36.084, rel=1e-4)


def test_grid_arrays_are_read_only() -> None:
    grid = survey_grid(
        area_polygon(_rectangle(0, 0, 30, 30)),
        GOPRO,
        altitude_m=10.0,
        overlap_front=0.5,
        overlap_side=0.5,
    )
    with pytest.raises(ValueError):
        grid.viewpoints[0, 0] = 1.0


# -- property: random convex polygons ------------------------------------------------------
@given(
    points=st.lists(
        st.tuples(st.floats(-60, 60, allow_nan=False), st.floats(-60, 60, allow_nan=False)),
        min_size=3,
        max_size=9,
    ),
    sweep=st.one_of(st.none(), st.floats(0, 180, allow_nan=False)),
    overlap_front=st.floats(0.0, 0.95),
    overlap_side=st.floats(0.0, 0.95),
    altitude=st.floats(5.0, 30.0),
)
def test_random_convex_polygons_fully_covered(
    points: list[tuple[float, float]],
    sweep: float | None,
    overlap_front: float,
    overlap_side: float,
    altitude: float,
) -> None:
    hull = MultiPoint(points).convex_hull
    assume(isinstance(hull, Polygon) and hull.area >= 20.0)  # discarded, never "passed"
    assert isinstance(hull, Polygon)
    area = area_polygon(list(hull.exterior.coords))
    grid = survey_grid(
        area,
        GOPRO,
        altitude_m=altitude,
        overlap_front=overlap_front,
        overlap_side=overlap_side,
        sweep_angle_deg=sweep,
    )
    # Slivers count too: sample finer than a quarter of the hull's narrowest width.
    rect = np.asarray(hull.minimum_rotated_rectangle.exterior.coords)
    narrowest = float(np.hypot(*np.diff(rect, axis=0).T).min())
    assert_full_coverage(grid, GOPRO, step=min(1.0, narrowest / 4))
    assert_overlaps(grid, GOPRO)


@given(
    radii=st.lists(st.floats(8.0, 60.0), min_size=5, max_size=14),
    sweep=st.one_of(st.none(), st.floats(0, 180, allow_nan=False)),
    hole=st.booleans(),
)
def test_random_star_polygons_fully_covered(
    radii: list[float], sweep: float | None, hole: bool
) -> None:
    """Star-shaped rings are simple but usually concave: lanes get cut, cells appear."""
    angles = np.linspace(0.0, 2 * math.pi, len(radii), endpoint=False)
    ring = [(r * math.cos(a), r * math.sin(a)) for r, a in zip(radii, angles, strict=True)]
    holes = [[(-2.0, -2.0), (2.0, -2.0), (2.0, 2.0), (-2.0, 2.0)]] if hole else None
    area = area_polygon(ring, holes)
    grid = survey_grid(
        area, GOPRO, altitude_m=8.0, overlap_front=0.6, overlap_side=0.5, sweep_angle_deg=sweep
    )
    assert_full_coverage(grid, GOPRO, step=1.0)
    assert_overlaps(grid, GOPRO)
    # lanes come in flying order, each pass a straight, evenly triggered run
    assert np.all(np.diff(grid.lane_index) >= 0)
    assert np.all(np.diff(grid.lane_index) <= 1)
