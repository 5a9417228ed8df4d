"""Where a picture is taken relative to its viewpoint, and when the vehicle gets there.

Pure math on tuples, no I/O and no clock, so the camera scheduler and the post-flight
analysis measure pictures the same way and the numbers are tested by hand.

Each viewpoint has a *lane frame*: its position, the unit vector of the planned velocity
there (``along``: the normal of the plane a passing vehicle crosses) and the horizontal unit
vector to the right of it (``across``). Photogrammetry cares about the two offsets in that
frame: along the lane (front overlap) and across it (side overlap).

The vehicle's motion between two telemetry samples is taken as straight at the measured
velocity. At 50 Hz and 5 m/s a sample is at most 0.1 m old when the next arrives; the
prediction error over such a horizon is ``a dt^2 / 2``, a centimetre at 5 m/s^2, so the
first-order model is what the accuracy needs and nothing more.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

Vector3 = tuple[float, float, float]

MIN_CLOSING_SPEED_M_S = 0.05
"""Below this speed towards a plane (or a point) the vehicle is not approaching it: a
crossing predicted from such a rate would be seconds away and dominated by noise."""


def _sub(a: Sequence[float], b: Sequence[float]) -> Vector3:
    return (float(a[0]) - float(b[0]), float(a[1]) - float(b[1]), float(a[2]) - float(b[2]))


def _dot(a: Sequence[float], b: Sequence[float]) -> float:
    return float(a[0]) * float(b[0]) + float(a[1]) * float(b[1]) + float(a[2]) * float(b[2])


def _finite(values: Sequence[float]) -> bool:
    return all(math.isfinite(float(v)) for v in values)


@dataclass(frozen=True)
class LaneFrame:
    """A viewpoint and the unit vectors of its lane (NED)."""

    viewpoint: Vector3
    along: Vector3
    across: Vector3


def lane_frame(viewpoint: Sequence[float], direction: Sequence[float]) -> LaneFrame:
    """The frame of a viewpoint passed in ``direction`` (any length > 0, NED).

    ``across`` is horizontal and to the right of the direction of travel (north-bound: east).
    A purely vertical direction has no horizontal right: east is taken then."""
    if len(viewpoint) != 3 or not _finite(viewpoint):
        raise ValueError(f"viewpoint: must be 3 finite numbers, got {tuple(viewpoint)}")
    if len(direction) != 3 or not _finite(direction):
        raise ValueError(f"direction: must be 3 finite numbers, got {tuple(direction)}")
    norm = math.sqrt(_dot(direction, direction))
    if norm <= 1e-9:
        raise ValueError(f"direction: must not be zero, got {tuple(direction)}")
    along = (direction[0] / norm, direction[1] / norm, direction[2] / norm)
    horizontal = math.hypot(along[0], along[1])
    east = (0.0, 1.0, 0.0)
    across = (-along[1] / horizontal, along[0] / horizontal, 0.0) if horizontal > 1e-6 else east
    origin = (float(viewpoint[0]), float(viewpoint[1]), float(viewpoint[2]))
    return LaneFrame(origin, along, across)


def lane_offsets(frame: LaneFrame, position: Sequence[float]) -> tuple[float, float]:
    """``(along, across)`` of ``position`` from the viewpoint, in metres.

    ``along`` > 0: past the viewpoint's plane; ``across`` > 0: right of the lane."""
    delta = _sub(position, frame.viewpoint)
    return _dot(delta, frame.along), _dot(delta, frame.across)


def extrapolate(position: Sequence[float], velocity: Sequence[float], dt: float) -> Vector3:
    """Where straight motion at ``velocity`` takes ``position`` in ``dt`` seconds."""
    return (
        float(position[0]) + float(velocity[0]) * dt,
        float(position[1]) + float(velocity[1]) * dt,
        float(position[2]) + float(velocity[2]) * dt,
    )


def crossing_time(
    frame: LaneFrame, position: Sequence[float], velocity: Sequence[float], t_measured: float
) -> float | None:
    """When straight motion from ``position`` (measured at ``t_measured``) crosses the
    viewpoint's plane in the lane's direction; None if it is not closing on the plane.

    The result is before ``t_measured`` when the position is already past the plane."""
    offset = _dot(_sub(position, frame.viewpoint), frame.along)
    rate = _dot(velocity, frame.along)
    if not (math.isfinite(offset) and math.isfinite(rate)) or rate < MIN_CLOSING_SPEED_M_S:
        return None
    return t_measured - offset / rate


def closest_approach_time(
    viewpoint: Sequence[float],
    position: Sequence[float],
    velocity: Sequence[float],
    t_measured: float,
) -> float:
    """When straight motion from ``position`` (at ``t_measured``) is nearest ``viewpoint``.

    A vehicle that is not moving (or is moving away) is nearest now: ``t_measured``."""
    delta = _sub(position, viewpoint)
    speed2 = _dot(velocity, velocity)
    closing = -_dot(delta, velocity)
    if not (math.isfinite(speed2) and math.isfinite(closing)) or speed2 < 1e-12 or closing <= 0.0:
        return t_measured
    return t_measured + closing / speed2


def distance(a: Sequence[float], b: Sequence[float]) -> float:
    delta = _sub(a, b)
    return math.sqrt(_dot(delta, delta))


def horizontal_speed(velocity: Sequence[float]) -> float:
    return math.hypot(float(velocity[0]), float(velocity[1]))


def closing_speed(frame: LaneFrame, velocity: Sequence[float]) -> float:
    """Speed towards (positive) the viewpoint's plane, along the lane."""
    return _dot(velocity, frame.along)
