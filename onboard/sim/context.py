"""``SimContext``: the state every part of the simulated autopilot shares.

The link, the command handler, the flight logic, the telemetry and the camera each do one
job, but they act on one aircraft: the sim clock, PX4's parameter table, the airframe and
its controllers, the flight state (mode, armed, landed), the battery and the injected
faults. They all read it here, under the autopilot's one lock.
"""

from __future__ import annotations

from dataclasses import dataclass

import pymap3d

from onboard.sim.faults import Faults
from onboard.sim.mav import Sender
from onboard.sim.params import BOOT_ONLY_PARAMETERS, SimParams
from onboard.sim.physics import ZERO, Multicopter, Vec3


@dataclass
class Flight:
    """Mutable flight-logic state: PX4's commander and navigator as far as a test sees."""

    mode: str = "HOLD"
    # PX4's _nav_state_after_disarming: the last mode the user chose that does not
    # prevent arming (LAND and RTL do), taken again when the vehicle disarms.
    mode_after_disarm: str = "HOLD"
    armed: bool = False
    landed: bool = True
    armed_at_s: float = 0.0
    took_off: bool = False
    ground_contact_since_s: float | None = None
    landed_at_s: float | None = None
    takeoff_target_z: float = -2.5
    hold_target: Vec3 = ZERO
    land_target_xy: tuple[float, float] = (0.0, 0.0)
    rtl_phase: str = "climb"
    rtl_alt_z: float = -30.0
    offboard_failsafe: bool = False
    regain_since_s: float | None = None
    rc_present: bool = False
    yaw: float = 0.0


class SimContext:
    """The simulated aircraft as the autopilot's parts see it (see the module docstring)."""

    def __init__(
        self,
        params: SimParams,
        param_values: dict[str, float],
        vehicle: Multicopter,
        tx: Sender,
    ) -> None:
        self.params = params
        self.param_values = param_values
        # What PX4 acts on for boot-only parameters: frozen at boot.
        self.boot_values = {n: param_values[n] for n in BOOT_ONLY_PARAMETERS}
        self.vehicle = vehicle
        self.tx = tx
        self.t = 0.0  # sim clock (s since boot), advanced by the physics steps
        self.flight = Flight()
        self.faults = Faults()
        self.battery = params.battery_percent

    def p(self, name: str) -> float:
        """The parameter value PX4 acts on (the boot value for boot-only parameters)."""
        return self.boot_values.get(name, self.param_values[name])

    def local_ok(self) -> bool:
        return self.t >= self.params.local_position_after_s

    def global_ok(self) -> bool:
        return self.t >= self.params.global_position_after_s

    def armable(self) -> bool:
        low = self.battery < 100.0 * self.param_values["BAT_CRIT_THR"]
        return self.global_ok() and not low

    def boot_ms(self) -> int:
        return int(self.t * 1000) & 0xFFFFFFFF

    def geodetic(self, ned: Vec3) -> tuple[float, float, float]:
        """A local NED point as latitude, longitude (deg) and altitude (m AMSL)."""
        p = self.params
        lat, lon, alt = pymap3d.ned2geodetic(
            ned[0], ned[1], ned[2], p.home_lat_deg, p.home_lon_deg, p.home_alt_m
        )
        return float(lat), float(lon), float(alt)

    def ned(self, lat: float, lon: float) -> tuple[float, float]:
        """North and east (m) of a latitude and longitude about home."""
        p = self.params
        n, e, _d = pymap3d.geodetic2ned(
            lat, lon, p.home_alt_m, p.home_lat_deg, p.home_lon_deg, p.home_alt_m
        )
        return float(n), float(e)
