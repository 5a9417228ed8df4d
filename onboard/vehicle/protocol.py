"""The seam between the daemon and the aircraft.

The daemon, the streamer and the camera triggers talk to a :class:`Vehicle`; the MAVSDK
implementation lives in ``link.py``. Everything here is plain data so the state machine can
be tested against a scripted fake and the same code flies PX4 v1.16 through MAVSDK.

Nothing in this room knows planning math: a trajectory is anything with a ``duration`` and
a ``sample(t)`` returning position, velocity and kinematic acceleration (``u + g``).
"""

from __future__ import annotations

import enum
import math
from collections.abc import AsyncIterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

Vector3 = tuple[float, float, float]

NAN3: Vector3 = (math.nan, math.nan, math.nan)


class FlightMode(enum.Enum):
    """PX4's flight modes, in PX4's words (the names MAVSDK's telemetry reports)."""

    UNKNOWN = "UNKNOWN"
    READY = "READY"
    TAKEOFF = "TAKEOFF"
    HOLD = "HOLD"
    MISSION = "MISSION"
    RETURN_TO_LAUNCH = "RETURN_TO_LAUNCH"
    LAND = "LAND"
    OFFBOARD = "OFFBOARD"
    FOLLOW_ME = "FOLLOW_ME"
    MANUAL = "MANUAL"
    ALTCTL = "ALTCTL"
    POSCTL = "POSCTL"
    ACRO = "ACRO"
    STABILIZED = "STABILIZED"
    RATTITUDE = "RATTITUDE"


#: Modes a pilot selects on the RC: leaving OFFBOARD into one of them is a take-over.
PILOT_MODES = frozenset(
    {
        FlightMode.MANUAL,
        FlightMode.ALTCTL,
        FlightMode.POSCTL,
        FlightMode.ACRO,
        FlightMode.STABILIZED,
        FlightMode.RATTITUDE,
    }
)


# --------------------------------------------------------------------------------------
# Errors: one class per thing that can fail, so the daemon can say exactly what happened.
# --------------------------------------------------------------------------------------


class VehicleError(Exception):
    """Base of every failure talking to the aircraft; the message names the operation."""


class NotConnected(VehicleError):
    """An operation needs ``connect()`` first."""


class ConnectTimeout(VehicleError):
    """No autopilot heartbeat on the configured connection in time."""


class ConnectionFailed(VehicleError):
    """MAVSDK could not open the configured connection (bad URL, port in use...)."""


class HealthTimeout(VehicleError):
    """Local/global position or home did not become OK in time."""

    def __init__(self, message: str, missing: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.missing = tuple(missing)


class CommandTimeout(VehicleError):
    """The autopilot did not answer a command in time (link gone or autopilot busy)."""

    def __init__(self, what: str, timeout_s: float) -> None:
        super().__init__(f"{what}: no answer within {timeout_s:g} s")
        self.what = what
        self.timeout_s = timeout_s


class CommandRefused(VehicleError):
    """The autopilot answered a command with a refusal; ``result`` is MAVSDK's result name."""

    def __init__(self, what: str, result: str, detail: str = "") -> None:
        text = f"{what} refused: {result}"
        super().__init__(f"{text} ({detail})" if detail else text)
        self.what = what
        self.result = result


class ArmRefused(CommandRefused):
    """PX4 refused to arm (preflight checks); ``result`` says why as far as MAVSDK knows."""

    def __init__(self, result: str, detail: str = "") -> None:
        super().__init__("arm", result, detail)


class TakeoffRefused(CommandRefused):
    def __init__(self, result: str, detail: str = "") -> None:
        super().__init__("takeoff", result, detail)


class TakeoffTimeout(VehicleError):
    """The vehicle did not reach the take-off altitude in time."""


class LandTimeout(VehicleError):
    """The vehicle did not land and disarm in time."""


class OffboardRefused(CommandRefused):
    """PX4 refused OFFBOARD (no setpoints yet, or a failsafe/pilot prevents it)."""

    def __init__(self, result: str, detail: str = "") -> None:
        super().__init__("offboard start", result, detail)


class SetpointError(VehicleError):
    """A setpoint could not be handed to the link."""


class ParamError(VehicleError):
    """A parameter could not be read."""

    def __init__(self, name: str, result: str) -> None:
        super().__init__(f"parameter {name}: {result}")
        self.name, self.result = name, result  # which parameter, and MAVSDK's answer


# --------------------------------------------------------------------------------------
# Telemetry data.
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TelemetrySnapshot:
    """The latest of everything, readable without awaiting.

    Times are on the vehicle's clock (``monotonic()`` of the injected clock), so the stop
    rules compare like with like. ``last_telemetry_s`` is the newest arrival of any stream;
    ``nan`` means never.
    """

    position_ned: Vector3 = NAN3
    velocity_ned: Vector3 = NAN3
    position_time_s: float = math.nan
    attitude_euler_deg: Vector3 = NAN3  # roll, pitch, yaw
    flight_mode: FlightMode = FlightMode.UNKNOWN
    flight_mode_time_s: float = math.nan
    armed: bool = False
    in_air: bool = False
    battery_percent: float = math.nan
    battery_voltage_v: float = math.nan
    relative_altitude_m: float = math.nan
    last_telemetry_s: float = math.nan

    @property
    def speed(self) -> float:
        return math.sqrt(sum(v * v for v in self.velocity_ned))

    @property
    def yaw_deg(self) -> float:
        return self.attitude_euler_deg[2]


@dataclass(frozen=True)
class Health:
    local_position_ok: bool
    global_position_ok: bool
    home_position_ok: bool
    armable: bool

    @property
    def missing(self) -> tuple[str, ...]:
        names = (
            ("local position", self.local_position_ok),
            ("global position", self.global_position_ok),
            ("home position", self.home_position_ok),
        )
        return tuple(name for name, ok in names if not ok)


@dataclass(frozen=True)
class StatusText:
    severity: str  # MAVLink severity name: INFO, WARNING, CRITICAL...
    text: str
    time_s: float


@dataclass(frozen=True)
class MavlinkMessage:
    """A raw MAVLink message seen by the link, fields decoded from MAVSDK's JSON."""

    name: str
    system_id: int
    component_id: int
    fields: Mapping[str, Any]
    time_s: float  # arrival, vehicle clock


@dataclass(frozen=True)
class CommandAck:
    """A COMMAND_ACK: ``result`` is MAV_RESULT (0 accepted, 2 denied, 3 unsupported...)."""

    command: int
    result: int
    result_param2: int = 0

    @property
    def accepted(self) -> bool:
        return self.result == 0


# --------------------------------------------------------------------------------------
# What the vehicle room needs from the outside.
# --------------------------------------------------------------------------------------


class TrajectorySampleLike(Protocol):
    """Position, velocity and kinematic acceleration ``u + g`` (NED, SI)."""

    @property
    def position(self) -> Any: ...

    @property
    def velocity(self) -> Any: ...

    @property
    def acceleration(self) -> Any: ...


class Trajectory(Protocol):
    """Structurally matches ``onboard.planning.trajectory.SampledTrajectory``."""

    @property
    def duration(self) -> float: ...

    def sample(self, t: float) -> TrajectorySampleLike: ...


class Clock(Protocol):
    """Monotonic time and a way to wait for a deadline on it (injected for tests)."""

    def monotonic(self) -> float: ...

    async def sleep_until(self, deadline: float) -> None: ...


@runtime_checkable
class Vehicle(Protocol):
    """The aircraft as the daemon, streamer and camera see it. Every call has a timeout
    and raises a :class:`VehicleError` subclass naming what failed."""

    @property
    def telemetry(self) -> TelemetrySnapshot: ...

    @property
    def home_lla(self) -> tuple[float, float, float] | None:
        """Home (the origin of PX4's local NED frame): latitude, longitude (deg), altitude
        AMSL (m); ``None`` until the autopilot's HOME_POSITION has arrived."""

    @property
    def health(self) -> Health | None:
        """The autopilot's latest health report; ``None`` before the first."""

    async def connect(self) -> None: ...

    async def wait_healthy(self) -> Health: ...

    async def arm(self) -> None: ...

    async def disarm(self) -> None: ...

    async def takeoff(self, altitude_m: float) -> None: ...

    async def hold(self) -> None: ...

    async def land(self, wait: bool = True) -> None: ...

    async def rtl(self) -> None: ...

    async def start_offboard(self) -> None: ...

    async def stop_offboard(self) -> None:
        """Stop sending setpoints (the link's own re-sending too) and command HOLD."""

    async def release_offboard(self) -> None:
        """Stop all setpoint sending without commanding any mode (the pilot has it)."""

    async def send_setpoint(
        self, position: Vector3, velocity: Vector3, acceleration: Vector3, yaw_deg: float
    ) -> None: ...

    async def command_long(
        self, command: int, params: Sequence[float], target_component: int = 1
    ) -> CommandAck: ...

    def mavlink_messages(self, name: str) -> AsyncIterator[MavlinkMessage]: ...

    async def get_param_int(self, name: str) -> int: ...

    # Telemetry streams: every consumer gets its own iterator fed by the link's pumps.
    def positions(self) -> AsyncIterator[TelemetrySnapshot]: ...

    def attitudes(self) -> AsyncIterator[Vector3]: ...

    def flight_modes(self) -> AsyncIterator[FlightMode]: ...

    def armed_states(self) -> AsyncIterator[bool]: ...

    def batteries(self) -> AsyncIterator[float]: ...

    def status_texts(self) -> AsyncIterator[StatusText]: ...

    async def close(self) -> None: ...
