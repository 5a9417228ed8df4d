"""Problems shared by the planner tests (the seed paper's grid, lawnmowers, straight legs)."""

from __future__ import annotations

import numpy as np

from onboard.planning.problem import PlanningProblem, make_problem

# PX4 SIH's airframe (drag SIH_KDV / SIH_MASS, MPC_TILTMAX_AIR, MPC_XY_VEL_MAX) and the
# planner's limits for it (u_max 0.8 x 20 N/kg, MPC_Z_VEL_MAX_UP / _DN): bench/planner.py's.
SIH_AIRFRAME = {"drag_per_s": 1.0, "tilt_max_deg": 45.0, "v_max_horizontal": 12.0}
SIH_LIMITS = {"u_max": 16.0, "v_max": 12.0, "v_max_up": 3.0, "v_max_down": 1.5}


def paper_grid_points(altitude_m: float = 10.0) -> np.ndarray:
    """The paper's 30 m x 20 m grid: 4 lanes at x = 0, 10, 20, 30, 3 points at y = 0, 10, 20."""
    points = []
    for lane, x in enumerate((0.0, 10.0, 20.0, 30.0)):
        ys = (0.0, 10.0, 20.0) if lane % 2 == 0 else (20.0, 10.0, 0.0)
        points.extend([x, y, -altitude_m] for y in ys)
    return np.array(points)


def paper_grid(switching_points: int = 3) -> PlanningProblem:
    return make_problem(
        paper_grid_points(), u_max=12.0, v_max=10.0, v_blur=None, switching_points=switching_points
    )


def lawnmower(
    lanes: int,
    per_lane: int,
    lane_spacing: float,
    point_spacing: float,
    *,
    altitude_m: float = 50.0,
    **limits: float | int | None,
) -> PlanningProblem:
    points = []
    for lane in range(lanes):
        ys = np.arange(per_lane) * point_spacing
        if lane % 2:
            ys = ys[::-1]
        points.extend([lane * lane_spacing, y, -altitude_m] for y in ys)
    return make_problem(np.array(points), **limits)  # type: ignore[arg-type]
