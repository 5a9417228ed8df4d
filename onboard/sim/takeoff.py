"""PX4 v1.16's smooth takeoff (``mc_pos_control/Takeoff``), pure.

Why the simulator needs it: PX4 SITL left the ground 4.0 s after arming (its ground truth;
0.3 m by MAVSDK's altitude at 4.8 s), the simulator's earlier fixed spool-and-ramp at 1.9 s
(2.9 s). PX4's sequence:

- ``spoolup``: for ``COM_SPOOLUP_TIME`` after arming the controller commands no thrust
  (a setpoint of 100 m/s^2 down, integrators reset);
- ``ready_for_takeoff`` until a setpoint asks to climb (``want_takeoff``);
- ``rampup`` for ``MPC_TKO_RAMP_T``: the upward velocity limit of the position controller
  ramps from ``-g / MPC_Z_VEL_P_ACC`` (a *downward* limit: exactly zero thrust at rest) to
  the climb limit, so the thrust rises from nothing and the vertical integrator winds up
  against the ground before the vehicle lifts;
- ``flight``, until the land detector says landed (back to ``ready_for_takeoff``).

Disarming returns to ``disarmed`` from any state.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from onboard.constants import GRAVITY


class TakeoffState(IntEnum):
    """``takeoff_status_s::TAKEOFF_STATE_*`` (the order is PX4's: comparisons are used)."""

    DISARMED = 1
    SPOOLUP = 2
    READY_FOR_TAKEOFF = 3
    RAMPUP = 4
    FLIGHT = 5


@dataclass
class TakeoffHandling:
    """``TakeoffHandling``: the state machine and the upward velocity limit of its ramp."""

    spoolup_time_s: float = 1.0  # COM_SPOOLUP_TIME
    ramp_time_s: float = 3.0  # MPC_TKO_RAMP_T
    velocity_p_gain: float = 4.0  # MPC_Z_VEL_P_ACC: where the ramp starts
    state: TakeoffState = TakeoffState.DISARMED
    ramp_progress: float = 0.0
    _armed_for_s: float = 0.0

    @property
    def ramp_initial_vz(self) -> float:
        """``generateInitialRampValue``: the upward limit at which the velocity loop asks
        exactly ``-g`` of a vehicle at rest, i.e. no thrust."""
        return -GRAVITY / max(self.velocity_p_gain, 0.01)

    def update_state(self, armed: bool, landed: bool, want_takeoff: bool, dt: float) -> None:
        """``updateTakeoffState`` (the spool-up hysteresis counts time armed)."""
        self._armed_for_s = self._armed_for_s + dt if armed else 0.0
        if not armed:
            self.state = TakeoffState.DISARMED
            return
        if self.state == TakeoffState.DISARMED:
            self.state = TakeoffState.SPOOLUP
        if self.state == TakeoffState.SPOOLUP and self._armed_for_s >= self.spoolup_time_s:
            self.state = TakeoffState.READY_FOR_TAKEOFF
        if self.state == TakeoffState.READY_FOR_TAKEOFF and want_takeoff:
            self.state = TakeoffState.RAMPUP
            self.ramp_progress = 0.0
        if self.state == TakeoffState.RAMPUP and self.ramp_progress >= 1.0:
            self.state = TakeoffState.FLIGHT
        if self.state == TakeoffState.FLIGHT and landed:
            self.state = TakeoffState.READY_FOR_TAKEOFF

    def skip_to_flight(self) -> None:
        """Already flying (a simulation started in the air): PX4's ``skip_takeoff``."""
        self.state = TakeoffState.FLIGHT
        self.ramp_progress = 1.0

    def update_ramp(self, dt: float, desired_vz_up: float) -> float:
        """``updateRamp``: the upward velocity limit (m/s, positive up) for this step."""
        if self.state < TakeoffState.RAMPUP:
            return self.ramp_initial_vz
        if self.state == TakeoffState.RAMPUP:
            if self.ramp_time_s > dt:
                self.ramp_progress += dt / self.ramp_time_s
            else:
                self.ramp_progress = 1.0
            if self.ramp_progress < 1.0:
                start = self.ramp_initial_vz
                return start + self.ramp_progress * (desired_vz_up - start)
        return desired_vz_up
