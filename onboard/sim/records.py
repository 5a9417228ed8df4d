"""What the simulated autopilot saw and did, recorded for tests and the demo."""

from __future__ import annotations

from dataclasses import dataclass

from onboard.sim.physics import Vec3


@dataclass(frozen=True)
class ReceivedSetpoint:
    """One SET_POSITION_TARGET_LOCAL_NED as received (time on the sim's clock, s)."""

    time_s: float
    type_mask: int
    coordinate_frame: int
    position: Vec3
    velocity: Vec3
    acceleration: Vec3
    yaw: float
    source_system: int
    source_component: int


@dataclass(frozen=True)
class CommandRecord:
    """A command received and the result it was acked with (``None``: not acked)."""

    time_s: float
    command: int
    params: tuple[float, ...]
    result: int | None
    source_system: int
    source_component: int


@dataclass(frozen=True)
class TriggerRecord:
    time_s: float
    sequence: int
    position_ned: Vec3
    velocity_ned: Vec3
    feedback_sent: bool


@dataclass(frozen=True)
class SimSnapshot:
    """The simulator's state at one instant, for tests and the demo."""

    time_s: float
    position_ned: Vec3
    velocity_ned: Vec3
    acceleration_ned: Vec3
    attitude_rpy: Vec3
    mode: str
    armed: bool
    landed: bool
    armable: bool
    local_position_ok: bool
    global_position_ok: bool
    offboard_failsafe: bool
    link_up: bool
    setpoints_received: int
    last_setpoint: ReceivedSetpoint | None
    triggers: int
    battery_percent: float
    wind_ned: Vec3
    rc_present: bool
