"""Physical constants every room shares; a module of no room, so any room may import it.

Gravity is written once: PX4's local frame is NED (z down), so the gravity vector points
along +z. PX4 itself uses CONSTANTS_ONE_G = 9.80665; the project keeps 9.81 everywhere
(planner, simulator, verifier, feed-forward) because what matters is that one value is used
on both sides of every comparison.
"""

from __future__ import annotations

from typing import Final

GRAVITY: Final[float] = 9.81  # m/s²
GRAVITY_NED: Final[tuple[float, float, float]] = (0.0, 0.0, GRAVITY)
# m/s: the least speed limit anything takes (the configuration, a vehicle profile, a request,
# PROBLEM.json): below a millimetre per second a typo, and the planner's durations overflow.
MIN_SPEED_M_S: Final[float] = 1.0e-3
