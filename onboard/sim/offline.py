"""Fly a setpoint profile through the simulator's vehicle model without a clock or a link
(pure): what the autopilot's physics thread does, as fast as Python runs it.

The setpoint is held between its 50 Hz updates, as PX4 holds the last
trajectory_setpoint; the samples are taken at ``sample_hz`` like telemetry would be.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Protocol

from onboard.sim.estimator import GnssInsEstimator
from onboard.sim.physics import Multicopter, Setpoint, Vec3
from onboard.sim.px4_control import CONTROL_DEFAULTS


def _vec3(values: Sequence[float]) -> Vec3:
    return (float(values[0]), float(values[1]), float(values[2]))


class _SampleLike(Protocol):
    position: Vec3
    velocity: Vec3
    acceleration: Vec3


class Profile(Protocol):
    @property
    def duration(self) -> float: ...

    def sample(self, t: float) -> _SampleLike: ...


def hovering(
    position: Vec3, params: Mapping[str, float] | None = None, noise_seed: int | None = None
) -> Multicopter:
    """A vehicle hovering still at ``position`` (NED) with PX4 v1.16 / SIH defaults;
    with ``noise_seed`` it flies on EKF2's estimate from SIH's noisy sensors."""
    merged = dict(CONTROL_DEFAULTS) | dict(params or {})
    estimator = None if noise_seed is None else GnssInsEstimator(merged, noise_seed)
    mc = Multicopter(merged, estimator=estimator)
    mc.body.position = position
    mc.start_in_air()
    return mc


def fly_profile(
    profile: Profile,
    start: Vec3,
    params: Mapping[str, float] | None = None,
    physics_hz: float = 250.0,
    setpoint_hz: float = 50.0,
    sample_hz: float = 50.0,
    preroll_s: float = 1.0,
    noise_seed: int | None = None,
) -> tuple[list[tuple[float, Vec3]], list[tuple[float, Vec3]]]:
    """Fly ``profile`` from a hover at ``start``: (t, position) and (t, velocity) samples."""
    mc = hovering(start, params, noise_seed)
    dt = 1.0 / physics_hz
    per_sp = max(1, round(physics_hz / setpoint_hz))
    per_sample = max(1, round(physics_hz / sample_hz))
    n0 = round(-preroll_s * physics_hz)
    n1 = round(profile.duration * physics_hz)
    pos: list[tuple[float, Vec3]] = []
    vel: list[tuple[float, Vec3]] = []
    sp: Setpoint | None = None
    for k in range(n0, n1 + 1):
        t = k * dt
        if sp is None or (k - n0) % per_sp == 0:
            s = profile.sample(max(t, 0.0))
            sp = Setpoint(_vec3(s.position), _vec3(s.velocity), _vec3(s.acceleration))
        mc.step(sp, 0.0, dt, True)
        if (k - n0) % per_sample == 0:
            pos.append((t + dt, mc.position))
            vel.append((t + dt, mc.velocity))
    return pos, vel
