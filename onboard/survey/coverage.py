"""Area polygon (local metres) -> ordered viewpoints that photograph all of it.

The pattern is QGroundControl's Survey: parallel lanes at a sweep angle, flown back and
forth. Conventions, as in QGC:

* Frame: local NED, ``(north, east)`` metres about home; viewpoints are ``(n, e, -altitude)``.
* ``sweep_angle_deg`` is the lane heading, degrees clockwise from north, in [0, 180).
* Landscape (the default): the image width lies across the lane, so the side overlap uses
  the footprint width and the front overlap the footprint height. The camera's image "up"
  points along the lane, so the vehicle (or gimbal) must hold yaw ``camera_yaw_deg`` for
  the whole survey (a 180 deg flip between lanes is harmless: the footprint is the same).

Coverage is guaranteed by construction, not by hoping the lanes reach: lane k's images
span the strip ``|w - w_k| <= across / 2`` (w: across-lane coordinate); the strips tile the
area's across extent with spacing ``across * (1 - overlap_side)``; on each lane the images
are spread over the full along-lane extent of the area *inside that strip* (not just where
the lane's centre line crosses it), first and last image placed so their footprint ends on
the area's edge, evenly spaced at most ``along * (1 - overlap_front)`` apart. So every
point of the area lies in every strip it falls into, and that strip's images cover it.

A concave area (or a hole) can cut a lane into pieces. The pieces are grouped into cells
(boustrophedon cellular decomposition: a cell continues while each piece touches exactly
one piece on the previous lane), each cell is flown back and forth, and cells are chained
greedily from home, entering each at the nearest of its four corners.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import MultiPoint, Polygon

from onboard.survey.camera import Camera, check_blur, check_shutter, v_blur
from onboard.survey.errors import SurveyError
from onboard.survey.geo import pairs

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

MAX_OVERLAP = 0.95
MAX_VIEWPOINTS = 100_000  # a sanity bound on memory; the planner sets its own, lower one
ZERO_AREA_M2 = 1e-6
MAX_COORDINATE_M = 1.0e7
"""No survey vertex is 10 000 km from home; refusing beyond keeps areas and lane
arithmetic far from float overflow (a 1e300 m vertex squares to inf)."""


@dataclass(frozen=True, eq=False)  # arrays inside: compare fields explicitly
class SurveyGrid:
    """Where the pictures must be taken, and what they will be like.

    ``viewpoints`` is (N, 3) local NED in flying order; ``lane_index[i]`` is the pass
    (straight run) viewpoint i belongs to, counted in flying order (0, 0, 0, 1, 1, ...).
    ``footprint_m`` is (width, height) along the image axes; ``footprint_across_m`` and
    ``footprint_along_m`` are the same two numbers relative to the lanes.
    ``v_blur`` (m/s) is ``None`` when no shutter time is known.
    """

    altitude_m: float
    gsd_m: float
    footprint_m: tuple[float, float]
    footprint_across_m: float
    footprint_along_m: float
    overlap_front: float
    overlap_side: float
    lane_spacing_m: float
    trigger_spacing_m: float
    sweep_angle_deg: float
    camera_yaw_deg: float
    landscape: bool
    v_blur: float | None
    max_blur_px: float
    shutter_s: float | None
    viewpoints: FloatArray
    lane_index: IntArray
    area: Polygon

    @property
    def n_viewpoints(self) -> int:
        return int(self.viewpoints.shape[0])

    @property
    def n_lanes(self) -> int:
        """Number of straight passes flown (a lane cut by a concave area counts per piece)."""
        return int(self.lane_index.max()) + 1 if self.lane_index.size else 0

    def footprint_polygons(self) -> list[Polygon]:
        """Each viewpoint's ground footprint, oriented by ``camera_yaw_deg``."""
        return [
            footprint_polygon(
                p[0], p[1], self.footprint_along_m, self.footprint_across_m, self.sweep_angle_deg
            )
            for p in self.viewpoints
        ]


def footprint_polygon(
    north: float, east: float, along_m: float, across_m: float, sweep_angle_deg: float
) -> Polygon:
    """The ground rectangle seen from (north, east): ``along_m`` on the lane heading."""
    a = math.radians(sweep_angle_deg)
    d = np.array([math.cos(a), math.sin(a)])  # along the lane (n, e)
    c = np.array([-math.sin(a), math.cos(a)])  # across, to the right of the heading
    centre = np.array([north, east])
    corners = [
        centre + sa * along_m / 2 * d + sc * across_m / 2 * c
        for sa, sc in ((1, 1), (1, -1), (-1, -1), (-1, 1))
    ]
    return Polygon(corners)


# -- input checks ---------------------------------------------------------------------------
def _ring(points: Sequence[Sequence[float]], field: str) -> np.ndarray:
    ring = pairs(points, field, "must be a list of [north, east] pairs in metres")
    bad = np.flatnonzero(~np.isfinite(ring).all(axis=1))
    if bad.size:
        i = int(bad[0])
        raise SurveyError(field, f"vertex {i} is not finite: {ring[i].tolist()!r}")
    far = np.flatnonzero((np.abs(ring) > MAX_COORDINATE_M).any(axis=1))
    if far.size:
        i = int(far[0])
        raise SurveyError(
            field,
            f"vertex {i} at {ring[i].tolist()!r} m is more than {MAX_COORDINATE_M:g} m from home",
        )
    if len(ring) >= 2 and np.array_equal(ring[0], ring[-1]):
        ring = ring[:-1]  # an explicitly closed ring
    distinct = np.unique(ring, axis=0) if len(ring) else ring
    if len(distinct) < 3:
        raise SurveyError(field, f"needs at least 3 distinct vertices, got {len(distinct)}")
    if MultiPoint([tuple(p) for p in distinct]).convex_hull.area <= ZERO_AREA_M2:
        raise SurveyError(field, "has zero area (its vertices are collinear)")
    return ring


def _where(reason: str) -> str:
    return reason.replace("[", " at [", 1) if "[" in reason else reason


def area_polygon(
    outer: Sequence[Sequence[float]],
    holes: Sequence[Sequence[Sequence[float]]] | None = None,
    *,
    field: str = "area_ned",
    holes_field: str = "holes_ned",
    max_area_m2: float | None = None,
) -> Polygon:
    """Validate an area (north/east metres) and its holes into a shapely polygon.

    A self-intersecting ring is refused, never repaired: ``make_valid`` would turn a bow tie
    into two triangles and fly a survey nobody asked for.
    """
    shell = _ring(outer, field)
    shell_polygon = Polygon(shell)
    if not shell_polygon.is_valid:
        raise SurveyError(
            field, f"is not a simple polygon: {_where(shapely.is_valid_reason(shell_polygon))}"
        )
    rings = []
    for i, hole in enumerate(holes or ()):
        hole_field = f"{holes_field}[{i}]"
        ring = _ring(hole, hole_field)
        if not Polygon(ring).is_valid:
            reason = _where(shapely.is_valid_reason(Polygon(ring)))
            raise SurveyError(hole_field, f"is not a simple polygon: {reason}")
        if not shell_polygon.contains(Polygon(ring)):
            raise SurveyError(hole_field, f"must lie inside {field}")
        rings.append(ring)
    polygon = Polygon(shell, rings)
    if not polygon.is_valid:
        raise SurveyError(
            holes_field, f"holes overlap or touch: {_where(shapely.is_valid_reason(polygon))}"
        )
    polygon = shapely.normalize(polygon)
    if polygon.area <= ZERO_AREA_M2:
        raise SurveyError(field, "has zero area")
    if max_area_m2 is not None and polygon.area > max_area_m2:
        raise SurveyError(
            field,
            f"covers {polygon.area / 1e6:.3f} km^2, above the maximum of "
            f"{max_area_m2 / 1e6:.3f} km^2 (survey.max_area_m2)",
        )
    return polygon


def check_overlap(value: float, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SurveyError(field, f"must be a finite number in [0, {MAX_OVERLAP}], got {value!r}")
    if not 0.0 <= value <= MAX_OVERLAP:
        raise SurveyError(field, f"must be in [0, {MAX_OVERLAP}], got {value!r}")
    return float(value)


def _check_overlaps(front: float, side: float) -> tuple[float, float]:
    return check_overlap(front, "overlap_front"), check_overlap(side, "overlap_side")


def normalize_sweep_angle(sweep_angle_deg: float) -> float:
    if not isinstance(sweep_angle_deg, (int, float)) or not math.isfinite(sweep_angle_deg):
        raise SurveyError("sweep_angle_deg", f"must be a finite number, got {sweep_angle_deg!r}")
    if abs(sweep_angle_deg) > 360.0:  # 4500 for 45.00 flew lanes at 0 deg, without a word
        raise SurveyError("sweep_angle_deg", f"must be in [-360, 360] deg, got {sweep_angle_deg!r}")
    angle = float(sweep_angle_deg) % 180.0
    return 0.0 if math.isclose(angle, 180.0) else angle


# -- lanes ----------------------------------------------------------------------------------
def _rotated(polygon: Polygon, sweep_angle_deg: float) -> Polygon:
    """The polygon in lane coordinates: u along the lane heading, w across (to its right)."""
    a = math.radians(sweep_angle_deg)
    ca, sa = math.cos(a), math.sin(a)
    return shapely.affinity.affine_transform(polygon, [ca, sa, -sa, ca, 0.0, 0.0])


def _count(extent: float, footprint: float, spacing: float) -> int:
    """Images of size ``footprint`` at most ``spacing`` apart needed to span ``extent``."""
    if extent <= footprint:
        return 1
    return math.ceil((extent - footprint) / spacing - 1e-9) + 1


@dataclass(frozen=True)
class _Segment:
    lane: int
    w: float
    u_lo: float
    u_hi: float


def _lane_segments(
    rotated: Polygon, across: float, along: float, lane_spacing: float
) -> list[_Segment]:
    u_min, w_min, u_max, w_max = rotated.bounds
    n_lanes = _count(w_max - w_min, across, lane_spacing)
    span = (n_lanes - 1) * lane_spacing
    w0 = 0.5 * (w_min + w_max) - 0.5 * span  # centred: equal margin on both edges
    lanes_w = w0 + lane_spacing * np.arange(n_lanes)
    strips = shapely.box(u_min - 1.0, lanes_w - across / 2, u_max + 1.0, lanes_w + across / 2)
    pieces, owner = shapely.get_parts(shapely.intersection(rotated, strips), return_index=True)
    keep = shapely.area(pieces) > ZERO_AREA_M2
    pieces, owner = pieces[keep], owner[keep]
    bounds = shapely.bounds(pieces)
    segments: list[_Segment] = []
    for lane in range(n_lanes):
        rows = bounds[owner == lane]
        if not len(rows):
            continue
        intervals = sorted(zip(rows[:, 0].tolist(), rows[:, 2].tolist(), strict=True))
        # Pieces closer than one image length are one run: splitting would add a turn to
        # save at most an image or two.
        merged = [list(intervals[0])]
        for lo, hi in intervals[1:]:
            if lo - merged[-1][1] < along:
                merged[-1][1] = max(merged[-1][1], hi)
            else:
                merged.append([lo, hi])
        segments.extend(_Segment(lane, float(lanes_w[lane]), lo, hi) for lo, hi in merged)
    return segments


def _cells(segments: list[_Segment]) -> list[list[_Segment]]:
    """Boustrophedon cells: runs of segments on consecutive lanes that touch one-to-one."""
    by_lane: dict[int, list[_Segment]] = {}
    for s in segments:
        by_lane.setdefault(s.lane, []).append(s)

    def touches(a: _Segment, b: _Segment) -> bool:
        return a.u_lo <= b.u_hi and b.u_lo <= a.u_hi

    cells: list[list[_Segment]] = []
    open_cell: dict[int, int] = {}  # id(segment on previous lane) -> cell index
    previous: list[_Segment] = []
    for lane in sorted(by_lane):
        current = by_lane[lane]
        if previous and previous[0].lane != lane - 1:
            previous = []
        next_open: dict[int, int] = {}
        for s in current:
            parents = [p for p in previous if touches(p, s)]
            if len(parents) == 1:
                children = [c for c in current if touches(parents[0], c)]
                if len(children) == 1 and id(parents[0]) in open_cell:
                    index = open_cell[id(parents[0])]
                    cells[index].append(s)
                    next_open[id(s)] = index
                    continue
            cells.append([s])
            next_open[id(s)] = len(cells) - 1
        open_cell, previous = next_open, current
    return cells


def _triggers(segment: _Segment, along: float, trigger_spacing: float) -> np.ndarray:
    extent = segment.u_hi - segment.u_lo
    n = _count(extent, along, trigger_spacing)
    if n == 1:
        return np.array([0.5 * (segment.u_lo + segment.u_hi)])
    return np.linspace(segment.u_lo + along / 2, segment.u_hi - along / 2, n)


def _order(
    cells: list[list[_Segment]], start_uw: tuple[float, float]
) -> list[tuple[_Segment, bool]]:
    """Chain the cells greedily from ``start_uw``; returns (segment, forward) in flying order.

    Each cell can be entered at four corners: its first or last lane, at either end.
    """
    # entries[c, k] for k = 2 * reverse_lanes + (not forward): the (u, w) of that corner
    entries = np.empty((len(cells), 4, 2))
    for c, cell in enumerate(cells):
        for reverse_lanes in (0, 1):
            first = cell[-1] if reverse_lanes else cell[0]
            entries[c, 2 * reverse_lanes] = (first.u_lo, first.w)
            entries[c, 2 * reverse_lanes + 1] = (first.u_hi, first.w)
    done = np.zeros(len(cells), dtype=bool)
    position = np.array(start_uw, dtype=float)
    plan: list[tuple[_Segment, bool]] = []
    for _ in range(len(cells)):
        distance = np.hypot(*(entries - position).transpose(2, 0, 1))
        distance[done] = np.inf
        index, corner = np.unravel_index(int(np.argmin(distance)), distance.shape)
        done[index] = True
        reverse_lanes, forward = bool(corner >= 2), bool(corner % 2 == 0)
        lanes = cells[index][::-1] if reverse_lanes else cells[index]
        for segment in lanes:
            plan.append((segment, forward))
            forward = not forward
        last, last_forward = plan[-1]
        position = np.array([last.u_hi if last_forward else last.u_lo, last.w])
    return plan


@dataclass(frozen=True)
class _Pattern:
    sweep_angle_deg: float
    viewpoints_ne: FloatArray
    lane_index: IntArray

    def viewpoints_at(self, altitude_m: float) -> FloatArray:
        """(N, 3) NED at ``altitude_m`` above home, read-only (a grid is a value)."""
        down = np.full(len(self.viewpoints_ne), -altitude_m)
        viewpoints: FloatArray = np.column_stack([self.viewpoints_ne, down])
        viewpoints.setflags(write=False)
        return viewpoints

    def read_only_lanes(self) -> IntArray:
        self.lane_index.setflags(write=False)
        return self.lane_index


def _pattern(
    polygon: Polygon,
    sweep_angle_deg: float,
    across: float,
    along: float,
    lane_spacing: float,
    trigger_spacing: float,
    start_ne: tuple[float, float],
    max_viewpoints: int,
    area_field: str,
) -> _Pattern:
    rotated = _rotated(polygon, sweep_angle_deg)
    u_min, w_min, u_max, w_max = rotated.bounds
    estimate = _count(w_max - w_min, across, lane_spacing) * _count(
        u_max - u_min, along, trigger_spacing
    )
    area_estimate = polygon.area / (lane_spacing * trigger_spacing)
    n_lanes = _count(w_max - w_min, across, lane_spacing)
    if min(estimate, area_estimate) > max_viewpoints or n_lanes > max_viewpoints:
        raise SurveyError(
            area_field,
            f"needs about {int(min(estimate, area_estimate))} viewpoints, more than the limit "
            f"of {max_viewpoints}: fly higher (coarser gsd_m), lower the overlaps or split the area",
        )
    segments = _lane_segments(rotated, across, along, lane_spacing)
    a = math.radians(sweep_angle_deg)
    ca, sa = math.cos(a), math.sin(a)
    start_uw = (ca * start_ne[0] + sa * start_ne[1], -sa * start_ne[0] + ca * start_ne[1])
    us: list[np.ndarray] = []
    ws: list[np.ndarray] = []
    lanes: list[np.ndarray] = []
    for k, (segment, forward) in enumerate(_order(_cells(segments), start_uw)):
        u = _triggers(segment, along, trigger_spacing)
        if not forward:
            u = u[::-1]
        us.append(u)
        ws.append(np.full(u.shape, segment.w))
        lanes.append(np.full(u.shape, k, dtype=np.int64))
    u_all, w_all = np.concatenate(us), np.concatenate(ws)
    if len(u_all) > max_viewpoints:
        raise SurveyError(
            area_field,
            f"needs {len(u_all)} viewpoints, more than the limit of {max_viewpoints}: fly "
            "higher (coarser gsd_m), lower the overlaps or split the area",
        )
    north = ca * u_all - sa * w_all
    east = sa * u_all + ca * w_all
    return _Pattern(sweep_angle_deg, np.column_stack([north, east]), np.concatenate(lanes))


def _candidate_angles(polygon: Polygon, across: float, lane_spacing: float) -> list[float]:
    """Sweep angles worth trying: along each convex-hull edge (the minimum-width direction
    of a convex set is parallel to one of its hull edges), fewest lanes first."""
    hull = np.asarray(polygon.convex_hull.exterior.coords)
    edges = np.diff(hull, axis=0)
    edges = edges[np.hypot(edges[:, 0], edges[:, 1]) > 1e-6]
    angles = np.unique(np.round(np.degrees(np.arctan2(edges[:, 1], edges[:, 0])) % 180.0, 9))
    angles = np.where(np.isclose(angles, 180.0), 0.0, angles)
    scored = []
    for angle in np.unique(angles):
        a = math.radians(float(angle))
        w = -math.sin(a) * hull[:, 0] + math.cos(a) * hull[:, 1]
        width = float(w.max() - w.min())
        scored.append((_count(width, across, lane_spacing), width, float(angle)))
    scored.sort()
    fewest = scored[0][0]
    return [angle for lanes, _, angle in scored if lanes == fewest][:4]


def _sweep_angles(
    polygon: Polygon, sweep_angle_deg: float | None, across: float, lane_spacing: float
) -> list[float]:
    """The requested angle, or (None) every angle worth trying."""
    if sweep_angle_deg is None:
        return _candidate_angles(polygon, across, lane_spacing)
    return [normalize_sweep_angle(sweep_angle_deg)]


def survey_grid(
    area: Polygon,
    camera: Camera,
    *,
    altitude_m: float,
    overlap_front: float,
    overlap_side: float,
    sweep_angle_deg: float | None = None,
    shutter_s: float | None = None,
    max_blur_px: float = 1.0,
    landscape: bool = True,
    start_ne: tuple[float, float] = (0.0, 0.0),
    max_viewpoints: int = MAX_VIEWPOINTS,
    area_field: str = "area_ned",
) -> SurveyGrid:
    """The survey grid over ``area`` (validated by :func:`area_polygon`).

    ``sweep_angle_deg=None`` chooses the angle with the fewest lanes, then the fewest passes
    and viewpoints. ``shutter_s=None`` uses the camera's default shutter. The first
    viewpoint is the lane end nearest ``start_ne`` (home), where the take-off leaves the
    vehicle.
    """
    if not isinstance(area, Polygon) or not area.is_valid or area.area <= ZERO_AREA_M2:
        raise SurveyError(area_field, "must be a valid polygon with area (use area_polygon)")
    overlap_front, overlap_side = _check_overlaps(overlap_front, overlap_side)
    check_blur(max_blur_px)
    shutter = camera.shutter_s if shutter_s is None else shutter_s
    check_shutter(shutter)
    gsd = camera.gsd(altitude_m)
    width, height = camera.footprint(altitude_m)
    across, along = (width, height) if landscape else (height, width)
    lane_spacing = across * (1.0 - overlap_side)
    trigger_spacing = along * (1.0 - overlap_front)
    args = (across, along, lane_spacing, trigger_spacing, start_ne, max_viewpoints, area_field)
    candidates = _sweep_angles(area, sweep_angle_deg, across, lane_spacing)
    best = min(
        (_pattern(area, angle, *args) for angle in candidates),
        key=lambda p: (int(p.lane_index[-1]), len(p.lane_index)),
    )
    yaw = best.sweep_angle_deg if landscape else (best.sweep_angle_deg + 90.0) % 360.0
    return SurveyGrid(
        altitude_m=float(altitude_m),
        gsd_m=gsd,
        footprint_m=(width, height),
        footprint_across_m=across,
        footprint_along_m=along,
        overlap_front=overlap_front,
        overlap_side=overlap_side,
        lane_spacing_m=lane_spacing,
        trigger_spacing_m=trigger_spacing,
        sweep_angle_deg=best.sweep_angle_deg,
        camera_yaw_deg=yaw,
        landscape=landscape,
        v_blur=None if shutter is None else v_blur(gsd, max_blur_px, shutter),
        max_blur_px=float(max_blur_px),
        shutter_s=shutter,
        viewpoints=best.viewpoints_at(altitude_m),
        lane_index=best.read_only_lanes(),
        area=area,
    )
