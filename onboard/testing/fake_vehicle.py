"""A scripted :class:`~onboard.vehicle.protocol.Vehicle` for unit tests of the streamer,
the camera triggers and the daemon's state machine.

It is not a simulator: it tracks setpoints perfectly, changes mode when told, and models a
link that can go down (setpoints lost, commands time out, telemetry goes silent). Time is
the injected clock's, so a test with ``ManualClock`` is deterministic.

It has a home from the start (PX4 SITL's default), as a connected autopilot does once
healthy; ``home_lla=None`` scripts the autopilot whose HOME_POSITION has not arrived.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass

from onboard.vehicle.protocol import (
    ArmRefused,
    Clock,
    CommandAck,
    CommandTimeout,
    FlightMode,
    Health,
    MavlinkMessage,
    NotConnected,
    OffboardRefused,
    ParamError,
    StatusText,
    TelemetrySnapshot,
    Vector3,
)

#: PX4 SITL's default home (latitude, longitude in degrees, altitude AMSL in metres).
SITL_HOME: tuple[float, float, float] = (47.3977429, 8.5455903, 489.3)


@dataclass(frozen=True)
class SentSetpoint:
    time_s: float
    position: Vector3
    velocity: Vector3
    acceleration: Vector3
    yaw_deg: float
    delivered: bool  # False when the link was down


class FakeVehicle:
    def __init__(
        self,
        clock: Clock,
        *,
        position: Vector3 = (0.0, 0.0, -10.0),
        mode: FlightMode = FlightMode.HOLD,
        armed: bool = True,
        in_air: bool = True,
        telemetry_period_s: float = 0.02,
        command_timeout_s: float = 1.0,
        params: dict[str, int] | None = None,
        track_setpoints: bool = True,
        home_lla: tuple[float, float, float] | None = SITL_HOME,
    ) -> None:
        self.clock = clock
        self.home_lla = home_lla
        self.position = position
        self.velocity: Vector3 = (0.0, 0.0, 0.0)
        self.yaw_deg = 0.0
        self.mode = mode
        self.mode_time_s = clock.monotonic()
        self.armed = armed
        self.in_air = in_air
        self.battery_percent = 90.0
        self.telemetry_period_s = telemetry_period_s
        self.command_timeout_s = command_timeout_s
        self.params = dict(params or {})
        self.track_setpoints = track_setpoints
        self.link_up = True
        self._link_down_at: float | None = None
        self.refuse_offboard = False
        self.refuse_arm: str | None = None
        self.offboard_ack_delay_s = 0.0
        self.setpoints: list[SentSetpoint] = []
        self.commands: list[tuple[float, int, tuple[float, ...], int]] = []
        self.hold_commands: list[float] = []  # times of acknowledged HOLDs
        self.hold_attempts: list[float] = []
        self.offboard_starts: list[float] = []
        self.releases: list[float] = []
        self.command_result = 0
        self._message_queues: dict[str, list[asyncio.Queue[MavlinkMessage]]] = {}

    # -- scripting ----------------------------------------------------------------------

    def set_mode(self, mode: FlightMode) -> None:
        self.mode = mode
        self.mode_time_s = self.clock.monotonic()

    def drop_link(self) -> None:
        self.link_up = False
        self._link_down_at = self.clock.monotonic()

    def restore_link(self) -> None:
        self.link_up = True
        self._link_down_at = None

    def push_message(self, name: str, fields: dict[str, object], component_id: int = 1) -> None:
        message = MavlinkMessage(name, 1, component_id, fields, self.clock.monotonic())
        for queue in self._message_queues.get(name, []):
            queue.put_nowait(message)

    # -- Vehicle ------------------------------------------------------------------------

    @property
    def telemetry(self) -> TelemetrySnapshot:
        now = self.clock.monotonic()
        seen = now if self._link_down_at is None else self._link_down_at
        last = math.floor(seen / self.telemetry_period_s) * self.telemetry_period_s
        return TelemetrySnapshot(
            position_ned=self.position,
            velocity_ned=self.velocity,
            position_time_s=last,
            attitude_euler_deg=(0.0, 0.0, self.yaw_deg),
            flight_mode=self.mode,
            flight_mode_time_s=self.mode_time_s,
            armed=self.armed,
            in_air=self.in_air,
            battery_percent=self.battery_percent,
            relative_altitude_m=-self.position[2],
            last_telemetry_s=last,
        )

    @property
    def health(self) -> Health:
        """Position estimates always good; home OK once ``home_lla`` is set."""
        home = self.home_lla is not None
        return Health(True, True, home_position_ok=home, armable=True)

    async def _command(self, what: str) -> None:
        if not self.link_up:
            await self.clock.sleep_until(self.clock.monotonic() + self.command_timeout_s)
            raise CommandTimeout(what, self.command_timeout_s)
        await asyncio.sleep(0)

    async def connect(self) -> None:
        await self._command("connect")

    async def wait_healthy(self) -> Health:
        await self._command("health")
        return self.health

    async def arm(self) -> None:
        await self._command("arm")
        if self.refuse_arm is not None:
            raise ArmRefused(self.refuse_arm)
        self.armed = True

    async def disarm(self) -> None:
        await self._command("disarm")
        self.armed = False

    async def takeoff(self, altitude_m: float) -> None:
        await self._command("takeoff")
        if not self.armed:
            raise NotConnected("takeoff: not armed")
        self.in_air = True
        self.position = (self.position[0], self.position[1], -altitude_m)
        self.set_mode(FlightMode.HOLD)

    async def hold(self) -> None:
        await self._command("hold")
        self.set_mode(FlightMode.HOLD)

    async def land(self, wait: bool = True) -> None:
        await self._command("land")
        self.set_mode(FlightMode.LAND)
        self.in_air = False
        self.armed = False

    async def rtl(self) -> None:
        await self._command("rtl")
        self.set_mode(FlightMode.RETURN_TO_LAUNCH)

    async def start_offboard(self) -> None:
        self.offboard_starts.append(self.clock.monotonic())
        if self.offboard_ack_delay_s > 0.0:
            await self.clock.sleep_until(self.clock.monotonic() + self.offboard_ack_delay_s)
        await self._command("offboard start")
        if self.refuse_offboard:
            raise OffboardRefused("COMMAND_DENIED")
        self.set_mode(FlightMode.OFFBOARD)

    async def stop_offboard(self) -> None:
        self.hold_attempts.append(self.clock.monotonic())
        await self._command("offboard stop (HOLD)")
        self.set_mode(FlightMode.HOLD)
        self.hold_commands.append(self.clock.monotonic())

    async def release_offboard(self) -> None:
        self.releases.append(self.clock.monotonic())

    async def send_setpoint(
        self, position: Vector3, velocity: Vector3, acceleration: Vector3, yaw_deg: float
    ) -> None:
        delivered = self.link_up
        self.setpoints.append(
            SentSetpoint(
                self.clock.monotonic(), position, velocity, acceleration, yaw_deg, delivered
            )
        )
        if delivered and self.track_setpoints and self.mode == FlightMode.OFFBOARD:
            self.position, self.velocity = position, velocity

    async def command_long(
        self, command: int, params: Sequence[float], target_component: int = 1
    ) -> CommandAck:
        self.commands.append((self.clock.monotonic(), command, tuple(params), target_component))
        await self._command(f"command {command}")
        return CommandAck(command, self.command_result)

    async def mavlink_messages(self, name: str) -> AsyncIterator[MavlinkMessage]:
        queue: asyncio.Queue[MavlinkMessage] = asyncio.Queue()
        self._message_queues.setdefault(name, []).append(queue)
        try:
            while True:
                yield await queue.get()
        finally:
            self._message_queues[name].remove(queue)

    async def get_param_int(self, name: str) -> int:
        await self._command(f"param {name}")
        if name not in self.params:
            raise ParamError(name, "DOES_NOT_EXIST")
        return self.params[name]

    async def positions(self) -> AsyncIterator[TelemetrySnapshot]:
        while True:
            await self.clock.sleep_until(self.clock.monotonic() + self.telemetry_period_s)
            if self.link_up:
                yield self.telemetry

    async def attitudes(self) -> AsyncIterator[Vector3]:
        while True:
            await self.clock.sleep_until(self.clock.monotonic() + self.telemetry_period_s)
            yield self.telemetry.attitude_euler_deg

    async def flight_modes(self) -> AsyncIterator[FlightMode]:
        last = None
        while True:
            await self.clock.sleep_until(self.clock.monotonic() + self.telemetry_period_s)
            if self.mode != last:
                last = self.mode
                yield self.mode

    async def armed_states(self) -> AsyncIterator[bool]:
        while True:
            await self.clock.sleep_until(self.clock.monotonic() + 1.0)
            yield self.armed

    async def batteries(self) -> AsyncIterator[float]:
        while True:
            await self.clock.sleep_until(self.clock.monotonic() + 1.0)
            yield self.battery_percent

    async def status_texts(self) -> AsyncIterator[StatusText]:
        await asyncio.Event().wait()
        yield StatusText("INFO", "", 0.0)  # pragma: no cover

    async def close(self) -> None:
        return None
