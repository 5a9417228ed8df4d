"""WGS-84 <-> local NED about home."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.survey.errors import SurveyError
from onboard.survey.geo import (
    check_home,
    geodetic_to_ned,
    latlon_ring_to_ne,
    ne_to_latlon,
    ned_to_geodetic,
)

HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (Zurich)


def test_round_trip_within_a_millimetre_over_5_km() -> None:
    rng = np.random.default_rng(7)
    bearings = rng.uniform(0.0, 2 * math.pi, 400)
    ranges = rng.uniform(0.0, 5000.0, 400)
    ranges[:8] = 5000.0
    ned = np.column_stack(
        [ranges * np.cos(bearings), ranges * np.sin(bearings), rng.uniform(-150.0, 20.0, 400)]
    )
    for home in (HOME, (-33.9, 151.2, 20.0), (64.1, -21.9, 0.0)):
        back = geodetic_to_ned(*ned_to_geodetic(ned, home).T, home)
        assert np.abs(back - ned).max() < 1e-3


def test_known_distances() -> None:
    # At 45 deg latitude one degree of latitude is 111 132 m and one of longitude 78 847 m
    # (WGS-84 meridian and parallel arcs), so 0.01 deg is 1111.3 m north / 788.5 m east.
    home = (45.0, 7.0, 100.0)
    north = geodetic_to_ned(45.01, 7.0, 100.0, home)
    east = geodetic_to_ned(45.0, 7.01, 100.0, home)
    assert north[0] == pytest.approx(1111.3, abs=0.5) and abs(north[1]) < 1e-6
    assert east[1] == pytest.approx(788.5, abs=0.5) and abs(east[0]) < 0.1
    # the ground curves away below the tangent plane: d > 0, about r^2 / (2 R) = 0.097 m
    assert north[2] == pytest.approx(1111.3**2 / (2 * 6.37e6), rel=0.02)
    # a point above home is straight up: d negative
    assert geodetic_to_ned(45.0, 7.0, 130.0, home) == pytest.approx([0.0, 0.0, -30.0], abs=1e-6)


def test_ring_conversion_is_vectorised_and_checked() -> None:
    ne = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 50.0]])
    latlon = ne_to_latlon(ne, HOME)
    ring = latlon_ring_to_ne(latlon.tolist(), HOME, "area")
    assert np.allclose(ring, ne, atol=1e-6)
    with pytest.raises(SurveyError, match="vertex 1 is not finite") as caught:
        latlon_ring_to_ne([[47.0, 8.0], [math.nan, 8.0], [47.1, 8.1]], HOME, "area")
    assert caught.value.field == "area"
    with pytest.raises(SurveyError, match="vertex 2 is not a valid") as caught:
        latlon_ring_to_ne([[47.0, 8.0], [47.0, 8.1], [95.0, 8.1]], HOME, "holes[0]")
    assert caught.value.field == "holes[0]"


@pytest.mark.parametrize(
    "home",
    [
        (math.nan, 8.0, 400.0),
        (47.0, 200.0, 400.0),
        (90.0, 8.0, 0.0),
        (47.0, 8.0, math.inf),
        (47.0, 8.0),
    ],
)
def test_bad_home_refused(home: tuple[float, ...]) -> None:
    with pytest.raises(SurveyError) as caught:
        check_home(home)
    assert caught.value.field == "home"
