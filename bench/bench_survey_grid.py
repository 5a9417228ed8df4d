"""Survey gridding speed: areas from a field to the 4 km^2 maximum, default camera.

Prints figures; asserts nothing (timing targets live here, not in unit tests).
The target: a 1 km x 1 km area at 80 m with 80 % front / 70 % side grids well under 1 s.
"""

from __future__ import annotations

import time

from onboard.cameras import load_camera_library
from onboard.survey.coverage import area_polygon, survey_grid


def _case(
    label: str,
    ring: list[tuple[float, float]],
    camera: str,
    altitude: float,
    front: float,
    side: float,
    holes: list[list[tuple[float, float]]] | None = None,
    repeat: int = 5,
) -> None:
    cameras = load_camera_library()
    area = area_polygon(ring, holes)
    best = float("inf")
    grid = None
    for _ in range(repeat):
        start = time.perf_counter()
        grid = survey_grid(
            area, cameras[camera], altitude_m=altitude, overlap_front=front, overlap_side=side
        )
        best = min(best, time.perf_counter() - start)
    assert grid is not None
    print(
        f"{label:<44} {grid.n_lanes:>5} lanes {grid.n_viewpoints:>6} viewpoints "
        f"{best * 1000:>8.1f} ms (best of {repeat}), sweep {grid.sweep_angle_deg:.1f} deg"
    )


def main() -> None:
    square_km = [(0.0, 0.0), (1000.0, 0.0), (1000.0, 1000.0), (0.0, 1000.0)]
    _case("1 km x 1 km, 80 m, 80/70 %, mavic3e", square_km, "dji-mavic3e-wide", 80.0, 0.8, 0.7)
    _case(
        "2 km x 2 km, 40 m, 80/70 %, mavic3e",
        [(0.0, 0.0), (2000.0, 0.0), (2000.0, 2000.0), (0.0, 2000.0)],
        "dji-mavic3e-wide",
        40.0,
        0.8,
        0.7,
    )
    # A comb: a 200 m base along east with ten 800 m teeth pointing north; every lane flown
    # east-west is cut into ten pieces (cells).
    comb = [(0.0, 0.0), (0.0, 1000.0)]
    for k in range(10):
        e_hi = 1000.0 - 100.0 * k
        comb += [(1000.0, e_hi), (1000.0, e_hi - 50.0), (200.0, e_hi - 50.0), (200.0, e_hi - 100.0)]
    comb = comb[:-1]
    _case("1 km comb, 10 teeth, 30 m, 80/70 %, mavic3e", comb, "dji-mavic3e-wide", 30.0, 0.8, 0.7)
    _case(
        "1 km x 1 km with 4 holes, thermal 640 at 60 m",
        square_km,
        "flir-vue-pro-r-640-13mm",
        60.0,
        0.8,
        0.7,
        holes=[
            [(x, y), (x + 80.0, y), (x + 80.0, y + 80.0), (x, y + 80.0)]
            for x, y in ((200.0, 200.0), (600.0, 200.0), (200.0, 600.0), (600.0, 600.0))
        ],
    )


if __name__ == "__main__":
    main()
