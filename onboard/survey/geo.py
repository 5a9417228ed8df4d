"""WGS-84 <-> local NED about the home point (pymap3d, the WGS-84 ellipsoid).

PX4's local frame is NED about the EKF origin, which is the home/take-off point for a
survey; everything the planner and the streamer see is in that frame. Altitudes handed in
here are ellipsoidal/AMSL as the autopilot reports them; only differences matter.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pymap3d
from numpy.typing import NDArray

from onboard.survey.errors import SurveyError

FloatArray = NDArray[np.float64]
Home = tuple[float, float, float]


def check_home(home: Sequence[float], field: str = "home") -> Home:
    """A home point (lat deg, lon deg, alt m) that geodesy can be done about."""
    try:
        lat, lon, alt = (float(v) for v in home)
    except (TypeError, ValueError):
        raise SurveyError(field, "must be [lat_deg, lon_deg, alt_m]") from None
    if not all(math.isfinite(v) for v in (lat, lon, alt)):
        raise SurveyError(field, f"must be finite numbers, got {list(home)!r}")
    if not -89.0 <= lat <= 89.0:  # NED is degenerate at the poles
        raise SurveyError(field, f"latitude must be in [-89, 89] deg, got {lat!r}")
    if not -180.0 <= lon <= 180.0:
        raise SurveyError(field, f"longitude must be in [-180, 180] deg, got {lon!r}")
    if not -500.0 <= alt <= 10_000.0:
        raise SurveyError(field, f"altitude must be in [-500, 10000] m, got {alt!r}")
    return lat, lon, alt


def geodetic_to_ned(
    lat_deg: FloatArray | float,
    lon_deg: FloatArray | float,
    alt_m: FloatArray | float,
    home: Home,
) -> FloatArray:
    """WGS-84 points -> local NED (..., 3) metres about ``home``."""
    lat0, lon0, alt0 = home
    n, e, d = pymap3d.geodetic2ned(
        np.asarray(lat_deg, dtype=float),
        np.asarray(lon_deg, dtype=float),
        np.asarray(alt_m, dtype=float),
        lat0,
        lon0,
        alt0,
    )
    return np.stack(np.broadcast_arrays(n, e, d), axis=-1).astype(float)


def ned_to_geodetic(ned: FloatArray, home: Home) -> FloatArray:
    """Local NED (..., 3) metres about ``home`` -> WGS-84 (..., 3) as (lat, lon, alt)."""
    lat0, lon0, alt0 = home
    ned = np.asarray(ned, dtype=float)
    lat, lon, alt = pymap3d.ned2geodetic(ned[..., 0], ned[..., 1], ned[..., 2], lat0, lon0, alt0)
    return np.stack(np.broadcast_arrays(lat, lon, alt), axis=-1).astype(float)


def pairs(points: Sequence[Sequence[float]], field: str, message: str) -> FloatArray:
    """``points`` as an (N, 2) float array, or ``SurveyError(field, message)``."""
    try:
        array = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        raise SurveyError(field, message) from None
    if array.ndim != 2 or array.shape[1] != 2:
        raise SurveyError(field, message)
    return array


def latlon_ring_to_ne(
    ring: Sequence[Sequence[float]], home: Home, field: str
) -> list[tuple[float, float]]:
    """A ring of (lat, lon) vertices -> (north, east) metres about ``home``.

    The vertices are put at the home altitude: the survey is planned over flat ground at
    take-off level, and the curvature drop (~2 m at 5 km) only shows in the ignored ``d``.
    """
    points = pairs(ring, field, "must be a list of [lat_deg, lon_deg] pairs")
    for i, (lat, lon) in enumerate(points):
        if not (math.isfinite(lat) and math.isfinite(lon)):
            raise SurveyError(field, f"vertex {i} is not finite: [{lat!r}, {lon!r}]")
        if not -90.0 <= lat <= 90.0 or not -180.0 <= lon <= 180.0:
            raise SurveyError(field, f"vertex {i} is not a valid [lat, lon]: [{lat!r}, {lon!r}]")
    ned = geodetic_to_ned(points[:, 0], points[:, 1], np.full(len(points), home[2]), home)
    return [(float(n), float(e)) for n, e in ned[:, :2]]


def ne_to_latlon(points_ne: FloatArray, home: Home) -> FloatArray:
    """(N, 2) north/east metres about ``home`` -> (N, 2) lat/lon degrees at home altitude."""
    points_ne = np.asarray(points_ne, dtype=float).reshape(-1, 2)
    ned = np.column_stack([points_ne, np.zeros(len(points_ne))])
    return ned_to_geodetic(ned, home)[:, :2]
