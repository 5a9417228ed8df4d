"""The vehicle profiles, ``vehicles.toml``: the airframe the planner plans for.

Kept out of ``planning/`` (which does no I/O). A profile error names the file, the profile
and the key; selecting a profile the library does not have lists the ones it does.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from onboard.config import Config, ConfigError, read_library
from onboard.constants import GRAVITY as G
from onboard.constants import MIN_SPEED_M_S
from onboard.resources import Traversable, resource

DEFAULT_VEHICLE_LIBRARY_PATH = resource("vehicles.toml")
MAX_DRAG_PER_S = 10.0  # the planner's own bound (onboard.planning.problem.MAX_DRAG_PER_S)


@dataclass(frozen=True)
class VehicleProfile:
    """An airframe as the planner sees it (SI; the sources are in vehicles.toml)."""

    name: str
    model: str
    mass_kg: float
    max_specific_thrust_n_per_kg: float
    drag_per_s: float
    tilt_max_deg: float
    v_max_horizontal: float
    v_max_up: float
    v_max_down: float
    tracking_lag_s: float | None = None

    def px4_params(self) -> dict[str, float]:
        """The profile in PX4's parameter names, as the flight predictor reads them
        (onboard/prediction.py); gains, inertia, rotor arm and lag keep PX4 v1.16's and
        SIH's defaults."""
        return {
            "SIH_MASS": self.mass_kg,
            "SIH_T_MAX": self.max_specific_thrust_n_per_kg * self.mass_kg / 4.0,
            "SIH_KDV": self.drag_per_s * self.mass_kg,
            "MPC_TILTMAX_AIR": self.tilt_max_deg,
            "MPC_XY_VEL_MAX": self.v_max_horizontal,
            "MPC_Z_VEL_MAX_UP": self.v_max_up,
            "MPC_Z_VEL_MAX_DN": self.v_max_down,
        }


_REQUIRED = (
    "mass_kg",
    "max_specific_thrust_n_per_kg",
    "drag_per_s",
    "tilt_max_deg",
    "v_max_horizontal",
    "v_max_up",
    "v_max_down",
)
_KEYS = frozenset((*_REQUIRED, "tracking_lag_s", "model"))


def _number(entry: Mapping[str, Any], key: str) -> float:
    value = entry[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{key}: must be a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{key}: must be a finite number")
    return number


def profile_from_mapping(name: str, entry: Mapping[str, Any]) -> VehicleProfile:
    """One library entry -> VehicleProfile; errors are ValueError ``KEY: message``."""
    unknown = sorted(set(entry) - _KEYS)
    if unknown:
        raise ValueError(f"{unknown[0]}: unknown key")
    for key in _REQUIRED:
        if key not in entry:
            raise ValueError(f"{key}: missing")
    values = {key: _number(entry, key) for key in _REQUIRED}
    lag = None if entry.get("tracking_lag_s") is None else _number(entry, "tracking_lag_s")
    model = entry.get("model", "")
    if not isinstance(model, str):
        raise ValueError(f"model: must be a string, got {model!r}")
    if values["mass_kg"] <= 0.0:
        raise ValueError("mass_kg: must be > 0 kg")
    thrust = values["max_specific_thrust_n_per_kg"]
    if not G < thrust <= 100.0:
        raise ValueError(
            f"max_specific_thrust_n_per_kg: must be in ({G}, 100] N/kg "
            "(at or below g the vehicle could not hover)"
        )
    if not 0.0 <= values["drag_per_s"] <= MAX_DRAG_PER_S:
        raise ValueError(f"drag_per_s: must be in [0, {MAX_DRAG_PER_S:g}] 1/s")
    tilt = values["tilt_max_deg"]
    if not 0.0 < tilt < 90.0:
        raise ValueError("tilt_max_deg: must be in (0, 90) degrees")
    if thrust * math.cos(math.radians(tilt)) < G:
        raise ValueError(
            f"tilt_max_deg: {thrust:g} N/kg cannot hover at {tilt:g} deg of tilt "
            f"(thrust x cos(tilt) = {thrust * math.cos(math.radians(tilt)):.2f} "
            f"< {G})"
        )
    for key in ("v_max_horizontal", "v_max_up", "v_max_down"):
        if not MIN_SPEED_M_S <= values[key] <= 40.0:
            raise ValueError(f"{key}: must be in [{MIN_SPEED_M_S:g}, 40] m/s")
    if lag is not None and not 0.0 <= lag <= 2.0:
        raise ValueError("tracking_lag_s: must be in [0, 2] s")
    return VehicleProfile(name=name, model=model, tracking_lag_s=lag, **values)


def _load(path: Path | Traversable) -> dict[str, VehicleProfile]:
    profiles: dict[str, VehicleProfile] = {}
    for name, entry in read_library(
        path, "vehicle library", "vehicle profile", "profile keys"
    ).items():
        try:
            profiles[name] = profile_from_mapping(name, entry)
        except ValueError as error:
            raise ConfigError(f"{path}: {name}.{error}") from None
    return profiles


def load_vehicle_library(path: str | Path | None = None) -> dict[str, VehicleProfile]:
    """Read the vehicle library (default: the package's ``resources/vehicles.toml``)."""
    return dict(_default_library() if path is None else _file_library(Path(path)))


@lru_cache(maxsize=1)
def _default_library() -> dict[str, VehicleProfile]:
    return _load(DEFAULT_VEHICLE_LIBRARY_PATH)


@lru_cache(maxsize=4)
def _file_library(path: Path) -> dict[str, VehicleProfile]:
    return _load(path)


def vehicle_profile(
    config: Config, library: Mapping[str, VehicleProfile] | None = None
) -> VehicleProfile:
    """The profile ``vehicle.profile`` names; ConfigError with the known ones if none."""
    profiles = load_vehicle_library() if library is None else library
    name = config.vehicle.profile
    if name not in profiles:
        raise ConfigError(
            f"vehicle.profile: unknown profile {name!r} (known: {', '.join(sorted(profiles))})"
        )
    return profiles[name]


@dataclass(frozen=True)
class PlannerAirframe:
    """What the planner gets from the profile and the configured limits together."""

    u_max: float  # N/kg: planner.thrust_fraction of the profile's, at most limits.u_max
    drag_per_s: float
    tilt_max_deg: float
    v_max_horizontal: float
    v_max_up: float
    v_max_down: float


def planner_airframe(config: Config, profile: VehicleProfile) -> PlannerAirframe:
    """The limits a plan for ``profile`` flies at: never above the airframe's own.

    ``u_max`` is ``planner.thrust_fraction`` of the airframe's maximum specific thrust, so the
    controller keeps a margin, and no more than ``limits.u_max``; the vertical rates are the
    lighter of the configured ones and the profile's. The tilt is the profile's (PX4's
    MPC_TILTMAX_AIR) less ``planner.tilt_margin_deg``: a plan at PX4's own tilt limit
    leaves the position controller no authority to win back an error, so the vehicle falls
    behind a bang-bang lane and never catches up (the demo survey in the simulator's PX4
    model: 6.8 m behind at 45 deg, 1.5 m at 35 deg).
    """
    return PlannerAirframe(
        u_max=min(
            config.limits.u_max,
            config.planner.thrust_fraction * profile.max_specific_thrust_n_per_kg,
        ),
        drag_per_s=profile.drag_per_s,
        tilt_max_deg=max(profile.tilt_max_deg - config.planner.tilt_margin_deg, 1.0),
        v_max_horizontal=profile.v_max_horizontal,
        v_max_up=min(config.limits.v_max_up, profile.v_max_up),
        v_max_down=min(config.limits.v_max_down, profile.v_max_down),
    )


def check_against_profile(config: Config, profile: VehicleProfile) -> None:
    """Refuse configured limits the airframe cannot fly (heavier than the profile allows)."""
    ceiling = config.planner.thrust_fraction * profile.max_specific_thrust_n_per_kg
    if config.limits.u_max > ceiling:
        raise ConfigError(
            f"limits.u_max: {config.limits.u_max:g} N/kg is above planner.thrust_fraction "
            f"{config.planner.thrust_fraction:g} x {profile.name}'s "
            f"{profile.max_specific_thrust_n_per_kg:g} N/kg = {ceiling:g}"
        )
    airframe = planner_airframe(config, profile)
    if config.planner.tilt_margin_deg >= profile.tilt_max_deg:
        raise ConfigError(
            f"planner.tilt_margin_deg: {config.planner.tilt_margin_deg:g} deg leaves no tilt "
            f"of {profile.name}'s {profile.tilt_max_deg:g} deg to plan with"
        )
    hover = airframe.u_max * math.cos(math.radians(airframe.tilt_max_deg))
    if hover < G:
        raise ConfigError(
            f"planner.thrust_fraction: u_max {airframe.u_max:g} N/kg cannot hover at "
            f"{profile.name}'s tilt limit {profile.tilt_max_deg:g} deg "
            f"(u_max x cos(tilt) = {hover:.2f} < {G})"
        )
