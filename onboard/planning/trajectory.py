"""A trajectory of constant-thrust pieces, and what the flight stack asks of it.

With constant thrust on each piece the state follows in closed form from the start state
(:func:`onboard.planning.dynamics.piece_factors`; with no drag the velocity is linear and
the position quadratic in time), so nothing is stored that could disagree with the pieces.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, overload

import numpy as np

from onboard.constants import GRAVITY_NED
from onboard.planning.dynamics import piece_factors, propagate
from onboard.planning.problem import FloatArray


@dataclass(frozen=True)
class TrajectorySample:
    """Position, velocity and the thrust acceleration ``u + g`` (NED, SI).

    ``acceleration`` is what the rotors must produce on top of gravity, ``u + g = v' + k v``:
    with drag it is not the kinematic ``v'``. PX4 turns an acceleration setpoint into thrust
    as if there were no drag, so this is the feed-forward that makes it fly the planned
    thrust (with ``k = 0`` the two coincide).
    """

    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray


class SampledTrajectory(Protocol):
    """What the streamer and the camera scheduler need, whatever produced the trajectory."""

    @property
    def duration(self) -> float: ...

    @property
    def waypoint_times(self) -> FloatArray: ...

    def sample(self, t: float | FloatArray) -> TrajectorySample: ...


@dataclass(frozen=True)
class PiecewiseThrustTrajectory:
    """``pieces`` of duration ``dt[k]`` and specific thrust ``thrust[k]`` (without gravity).

    Waypoint ``i`` is reached at the end of piece ``waypoint_piece_index[i]`` (``-1``: at the
    start). ``drag_per_s`` is the airframe's linear drag per unit mass the pieces were
    planned with (``v' = u + g - k v``).
    """

    start_position: FloatArray
    start_velocity: FloatArray
    dt: FloatArray  # (M,)
    thrust: FloatArray  # (M, 3)
    waypoint_piece_index: tuple[int, ...]
    gravity: FloatArray = field(default_factory=lambda: np.array(GRAVITY_NED))
    drag_per_s: float = 0.0
    # the knot times, positions and velocities (M + 1), integrated once by __post_init__
    knot_times: FloatArray = field(init=False, repr=False, compare=False)
    knot_positions: FloatArray = field(init=False, repr=False, compare=False)
    knot_velocities: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        dt = np.asarray(self.dt, dtype=float).reshape(-1)
        thrust = np.asarray(self.thrust, dtype=float).reshape(-1, 3)
        if dt.shape[0] != thrust.shape[0]:
            raise ValueError("dt and thrust must have one row per piece")
        if np.any(dt < 0.0):
            raise ValueError("piece durations must be >= 0")
        object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "thrust", thrust)
        object.__setattr__(self, "start_position", np.asarray(self.start_position, dtype=float))
        object.__setattr__(self, "start_velocity", np.asarray(self.start_velocity, dtype=float))
        object.__setattr__(self, "gravity", np.asarray(self.gravity, dtype=float))
        if not (np.isfinite(self.drag_per_s) and self.drag_per_s >= 0.0):
            raise ValueError("drag_per_s must be finite and >= 0")
        object.__setattr__(self, "drag_per_s", float(self.drag_per_s))
        knot_t = np.concatenate(([0.0], np.cumsum(dt)))
        knot_r, knot_v = propagate(
            self.drag_per_s, dt, self.start_position, self.start_velocity, thrust + self.gravity
        )
        object.__setattr__(self, "knot_times", knot_t)
        object.__setattr__(self, "knot_velocities", knot_v)
        object.__setattr__(self, "knot_positions", knot_r)

    @property
    def n_pieces(self) -> int:
        return int(self.dt.shape[0])

    @property
    def duration(self) -> float:
        return float(self.knot_times[-1])

    @property
    def waypoint_times(self) -> FloatArray:
        return np.array([self.knot_times[i + 1] for i in self.waypoint_piece_index])

    @property
    def waypoint_positions(self) -> FloatArray:
        return np.array([self.knot_positions[i + 1] for i in self.waypoint_piece_index])

    @property
    def waypoint_velocities(self) -> FloatArray:
        return np.array([self.knot_velocities[i + 1] for i in self.waypoint_piece_index])

    @overload
    def sample(self, t: float) -> TrajectorySample: ...
    @overload
    def sample(self, t: FloatArray) -> TrajectorySample: ...

    def sample(self, t: float | FloatArray) -> TrajectorySample:
        """State at time ``t`` (clamped to [0, duration]); vectorised over arrays of times.

        The acceleration is the thrust acceleration ``u + g`` (see :class:`TrajectorySample`).
        Times outside the trajectory are clamped to it; from the end on the acceleration is
        zero, so a streamer that runs past the end asks the vehicle to hold the final state.
        """
        scalar = np.ndim(t) == 0
        times = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        knot_t = self.knot_times
        k = np.clip(np.searchsorted(knot_t, times, side="right") - 1, 0, max(self.n_pieces - 1, 0))
        if self.n_pieces == 0:
            position = np.repeat(self.start_position[None, :], times.size, axis=0)
            velocity = np.repeat(self.start_velocity[None, :], times.size, axis=0)
            acceleration = np.zeros_like(position)
        else:
            tau = (times - knot_t[k])[:, None]
            acceleration = self.thrust[k] + self.gravity
            decay, phi1, phi2 = piece_factors(self.drag_per_s, tau)
            velocity = decay * self.knot_velocities[k] + phi1 * acceleration
            position = self.knot_positions[k] + phi1 * self.knot_velocities[k] + phi2 * acceleration
            at_end = np.asarray(t, dtype=float).reshape(-1) >= self.duration
            acceleration = (
                np.where(at_end[:, None], 0.0, acceleration) if np.any(at_end) else acceleration
            )
        if scalar:
            return TrajectorySample(position[0], velocity[0], acceleration[0])
        return TrajectorySample(position, velocity, acceleration)
