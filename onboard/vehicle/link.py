"""The aircraft through MAVSDK 4 (the native asyncio binding), for PX4 v1.16.

One ``Mavsdk`` instance, one autopilot (``first_autopilot``), every plugin created once at
``connect()``. The parts: ``telemetry_pumps`` (one pump task per MAVSDK stream, kept as a
:class:`TelemetrySnapshot` the streamer's stop rules and the camera triggers read without
awaiting), ``offboard_link`` (setpoints), ``raw_link`` (COMMAND_LONG, raw messages,
parameters); this class connects them and holds the actions (arm, take off, hold...).

Every call to the autopilot is bounded by ``asyncio.wait_for`` and fails with a
:class:`VehicleError` subclass naming the operation (``mavsdk_calls``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from dataclasses import dataclass
from functools import partialmethod
from typing import Any, TypeVar

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkError
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from onboard.vehicle.checks import require_positive, require_range
from onboard.vehicle.clock import MonotonicClock
from onboard.vehicle.mavsdk_calls import Refusal, bounded_call, need
from onboard.vehicle.offboard_link import OffboardLink
from onboard.vehicle.protocol import (
    ArmRefused,
    Clock,
    CommandAck,
    ConnectionFailed,
    ConnectTimeout,
    FlightMode,
    Health,
    HealthTimeout,
    LandTimeout,
    MavlinkMessage,
    StatusText,
    TakeoffRefused,
    TakeoffTimeout,
    TelemetrySnapshot,
    Vector3,
    VehicleError,
)
from onboard.vehicle.raw_link import RawLink
from onboard.vehicle.telemetry_pumps import TelemetryPumps

log = logging.getLogger(__name__)
T = TypeVar("T")

MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAVLINK_MSG_ID_CURRENT_MODE = 436


def route_mavsdk_logs(level: int = logging.INFO) -> None:
    """Send MAVSDK's C++ log lines to Python logging instead of stdout (called once)."""
    from mavsdk.logging import LogLevel, log_subscribe

    mavsdk_log = logging.getLogger("mavsdk")
    levels = {
        LogLevel.DEBUG: logging.DEBUG,
        LogLevel.INFO: logging.INFO,
        LogLevel.WARN: logging.WARNING,
        LogLevel.ERROR: logging.ERROR,
    }

    def forward(lvl: object, message: str, file: str | None, line: int) -> bool:
        py_level = levels.get(lvl, logging.INFO)
        if py_level >= level:
            mavsdk_log.log(py_level, "%s", message)
        return True

    log_subscribe(forward)


Snapshot = Callable[[], TelemetrySnapshot]


async def _healthy(pumps: TelemetryPumps) -> Health:
    """Until the health report has nothing missing and home's coordinates have come."""
    while True:
        health = pumps.health
        if health is not None and not health.missing and pumps.home_lla is not None:
            return health
        pumps.health_changed.clear()
        await pumps.health_changed.wait()


async def _reached(telemetry: Snapshot, clock: Clock, altitude_m: float) -> None:
    """Until in the air at ``altitude_m`` in HOLD; TakeoffRefused if another mode cut in."""
    left_ground = False
    while True:
        snap = telemetry()
        left_ground = left_ground or snap.in_air
        altitude_ok = snap.relative_altitude_m >= altitude_m - 0.5
        if left_ground and altitude_ok and snap.flight_mode == FlightMode.HOLD:
            return
        if left_ground and snap.flight_mode not in (FlightMode.TAKEOFF, FlightMode.HOLD):
            raise TakeoffRefused("INTERRUPTED", f"flight mode changed to {snap.flight_mode.value}")
        await clock.sleep_until(clock.monotonic() + 0.05)


async def _landed(telemetry: Snapshot, clock: Clock) -> None:
    while telemetry().in_air or telemetry().armed:
        await clock.sleep_until(clock.monotonic() + 0.1)


async def _open(mavsdk: Mavsdk, url: str, timeout_s: float) -> Any:
    """The first autopilot on ``url`` (MAVSDK's untyped System handle)."""
    try:
        await asyncio.wait_for(mavsdk.add_any_connection(url), timeout=timeout_s)
    except asyncio.TimeoutError:
        raise ConnectionFailed(f"opening {url}: timed out") from None
    except MavsdkError as error:
        raise ConnectionFailed(f"opening {url}: {error}") from None
    system = await mavsdk.first_autopilot(timeout_s=timeout_s)
    if system is None:
        raise ConnectTimeout(f"no autopilot heartbeat on {url} within {timeout_s:g} s")
    return system


@dataclass(frozen=True)
class _LinkTiming:
    """The link's own timeouts (s) and the stream rates it asks PX4 for (Hz; ``None``:
    PX4's default), checked by the constructor."""

    connect_s: float
    health_s: float
    takeoff_s: float
    land_s: float
    mode_hz: float | None
    position_hz: float | None


class MavsdkVehicle:
    """:class:`~onboard.vehicle.protocol.Vehicle` over MAVSDK; see the module docstring."""

    def __init__(
        self,
        connection_url: str,
        *,
        connect_timeout_s: float = 30.0,
        health_timeout_s: float = 60.0,
        command_timeout_s: float = 10.0,
        takeoff_timeout_s: float = 40.0,
        land_timeout_s: float = 120.0,
        component_type: ComponentType = ComponentType.COMPANION_COMPUTER,
        mode_rate_hz: float | None = 20.0,
        position_rate_hz: float | None = 50.0,
        clock: Clock | None = None,
    ) -> None:
        require_positive(
            "s",
            connect_timeout_s=connect_timeout_s,
            health_timeout_s=health_timeout_s,
            command_timeout_s=command_timeout_s,
            takeoff_timeout_s=takeoff_timeout_s,
            land_timeout_s=land_timeout_s,
        )
        require_range("mode_rate_hz", mode_rate_hz, 1.0, 50.0, "Hz")
        require_range("position_rate_hz", position_rate_hz, 1.0, 100.0, "Hz")
        self.connection_url = connection_url
        self.command_timeout_s = command_timeout_s  # the Vehicle protocol's
        self._timing = _LinkTiming(
            connect_timeout_s,
            health_timeout_s,
            takeoff_timeout_s,
            land_timeout_s,
            mode_rate_hz,
            position_rate_hz,
        )
        self._component_type = component_type
        self._clock: Clock = clock if clock is not None else MonotonicClock()
        self._mavsdk: Mavsdk | None = None
        self._telemetry: TelemetryAsync | None = None
        self._action: ActionAsync | None = None
        self._offboard: OffboardLink | None = None
        self._raw: RawLink | None = None
        self._pumps = TelemetryPumps(self._clock)

    # -- connection -----------------------------------------------------------------------

    @property
    def telemetry(self) -> TelemetrySnapshot:
        return self._pumps.snapshot

    @property
    def health(self) -> Health | None:
        return self._pumps.health

    @property
    def home_lla(self) -> tuple[float, float, float] | None:
        """Home (take-off point) as latitude, longitude (deg), altitude AMSL (m), once known."""
        return self._pumps.home_lla

    @property
    def recent_status_texts(self) -> tuple[StatusText, ...]:
        return tuple(self._pumps.recent_status)

    async def connect(self) -> None:
        if self._mavsdk is not None:
            return
        mavsdk = Mavsdk(Configuration.create_with_component_type(self._component_type))
        try:
            system = await _open(mavsdk, self.connection_url, self._timing.connect_s)
        except VehicleError:
            mavsdk.destroy()
            raise
        self._mavsdk = mavsdk
        # Plugins once, for the life of the connection (MAVSDK binds them to the system).
        self._telemetry = TelemetryAsync(system)
        self._action = ActionAsync(system)
        self._offboard = OffboardLink(system, self.command_timeout_s)
        target_system = 1
        with contextlib.suppress(Exception):
            target_system = int(await system.get_system_id())
        self._raw = RawLink(
            MavlinkDirectAsync(system),
            ParamAsync(system),
            target_system,
            self._clock,
            self.command_timeout_s,
        )
        self._pumps.start(self._telemetry)
        await self._request_mode_reports()
        await self._request_position_rate()
        log.info("connected to autopilot %d on %s", target_system, self.connection_url)

    async def _request_mode_reports(self) -> None:
        """MAVSDK reads the flight mode from HEARTBEAT, which PX4 sends at 1 Hz and will not
        send faster (mavlink_receiver.cpp refuses its SET_MESSAGE_INTERVAL): a pilot's
        take-over or a failsafe would go unseen for up to a second. PX4 also streams
        CURRENT_MODE, on its onboard link at 0.5 Hz, and at a higher interval it sends one
        whenever the mode changes; that is asked for and read beside HEARTBEAT."""
        if self._timing.mode_hz is None:
            return
        interval_us = 1e6 / self._timing.mode_hz
        try:
            ack = await self.command_long(
                MAV_CMD_SET_MESSAGE_INTERVAL, (float(MAVLINK_MSG_ID_CURRENT_MODE), interval_us)
            )
        except VehicleError as error:
            log.warning("CURRENT_MODE not asked for (%s): mode changes seen within 1 s", error)
            return
        if not ack.accepted:
            log.warning(
                "CURRENT_MODE refused (MAV_RESULT %d): mode changes seen within 1 s", ack.result
            )
            return
        raw = need(self._raw)
        self._pumps.start_mode_reports(lambda: raw.mavlink_messages("CURRENT_MODE"))

    async def _request_position_rate(self) -> None:
        """PX4's onboard link sends LOCAL_POSITION_NED at 30 Hz: a picture fired on position
        is then predicted from a sample up to 33 ms old (0.17 m of travel at 5 m/s); at
        50 Hz, 20 ms and 0.1 m. MAVSDK asks with MAV_CMD_SET_MESSAGE_INTERVAL; a refusal
        leaves the default rate, which still works, less precisely."""
        if self._timing.position_hz is None:
            return
        telemetry = need(self._telemetry)
        rate = self._timing.position_hz
        try:
            await self._call(
                "LOCAL_POSITION_NED rate", lambda: telemetry.set_rate_position_velocity_ned(rate)
            )
        except VehicleError as error:
            log.warning("LOCAL_POSITION_NED rate not raised to %g Hz (%s)", rate, error)

    async def close(self) -> None:
        await self._pumps.close()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
        self._mavsdk = None
        self._offboard = None

    async def __aenter__(self) -> MavsdkVehicle:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def _call(
        self, what: str, call: Callable[[], Awaitable[T]], refused: Refusal | None = None
    ) -> T:
        """One MAVSDK call: bounded, and every failure turned into a named VehicleError."""
        return await bounded_call(
            what, call, self.command_timeout_s, refused, self._pumps.status_detail
        )

    # -- telemetry streams: async iterators, one per consumer -------------------------------

    def _stream(self, name: str) -> AsyncIterator[Any]:
        need(self._telemetry)
        return self._pumps.subscribe(name)

    # the Vehicle protocol's streams, each what TelemetryPumps publishes under that name
    positions = partialmethod(_stream, "positions")
    attitudes = partialmethod(_stream, "attitudes")
    flight_modes = partialmethod(_stream, "flight_modes")
    armed_states = partialmethod(_stream, "armed")
    batteries = partialmethod(_stream, "batteries")
    status_texts = partialmethod(_stream, "status_texts")

    # -- health and actions ---------------------------------------------------------------

    async def wait_healthy(self) -> Health:
        """Wait until local and global position and home are OK (PX4 can then fly) and the
        home coordinates themselves have arrived (HOME_POSITION may trail the health flag,
        and WGS-84 survey areas are converted about it)."""
        need(self._telemetry)
        pumps = self._pumps
        try:
            return await asyncio.wait_for(_healthy(pumps), timeout=self._timing.health_s)
        except asyncio.TimeoutError:
            missing = pumps.health.missing if pumps.health else ("any health report",)
            if pumps.home_lla is None:
                missing = (*missing, "HOME_POSITION coordinates")
            raise HealthTimeout(
                f"not healthy after {self._timing.health_s:g} s: missing {', '.join(missing)}",
                missing,
            ) from None

    async def arm(self) -> None:
        await self._call("arm", need(self._action).arm, refused=ArmRefused)

    async def disarm(self) -> None:
        await self._call("disarm", need(self._action).disarm)

    async def takeoff(self, altitude_m: float) -> None:
        """Take off and return once hovering at ``altitude_m`` above home (PX4 in HOLD)."""
        if not (math.isfinite(altitude_m) and 1.0 <= altitude_m <= 500.0):
            raise ValueError(f"altitude_m: must be in [1, 500] m, got {altitude_m}")
        action = need(self._action)
        await self._call(
            "set takeoff altitude", lambda: action.set_takeoff_altitude(float(altitude_m))
        )
        await self._call("takeoff", action.takeoff, refused=TakeoffRefused)
        try:
            await asyncio.wait_for(
                _reached(lambda: self.telemetry, self._clock, altitude_m),
                timeout=self._timing.takeoff_s,
            )
        except asyncio.TimeoutError:
            snap = self.telemetry
            raise TakeoffTimeout(
                f"takeoff to {altitude_m:g} m not finished within {self._timing.takeoff_s:g} s "
                f"(altitude {snap.relative_altitude_m:.1f} m, mode {snap.flight_mode.value})"
            ) from None

    async def hold(self) -> None:
        await self._call("hold", need(self._action).hold)

    async def land(self, wait: bool = True) -> None:
        """Land here; with ``wait``, return once PX4 has landed and disarmed."""
        await self._call("land", need(self._action).land)
        if not wait:
            return
        try:
            await asyncio.wait_for(
                _landed(lambda: self.telemetry, self._clock), timeout=self._timing.land_s
            )
        except asyncio.TimeoutError:
            raise LandTimeout(f"not landed and disarmed within {self._timing.land_s:g} s") from None

    async def rtl(self) -> None:
        await self._call("return to launch", need(self._action).return_to_launch)

    # -- offboard -------------------------------------------------------------------------

    async def start_offboard(self) -> None:
        await need(self._offboard).start()

    async def stop_offboard(self) -> None:
        """Stop MAVSDK's own 20 Hz setpoint re-sending, then command HOLD.

        After a link drop, MAVSDK's re-sent stale setpoints would take PX4 straight back
        into OFFBOARD. The re-sending is ended first and locally (:meth:`release_offboard`),
        so it cannot outlive a HOLD that the dead link loses: ``offboard.stop()`` stops it
        only once its mode change is through (a stale setpoint reached the simulator after
        a 0.5 s drop under load). HOLD then goes as a command of its own, acked or raised.
        """
        await self.release_offboard()
        await self.hold()

    async def release_offboard(self) -> None:
        """Stop MAVSDK's re-sending of the last setpoint without commanding a mode (the
        pilot or PX4's failsafe has the vehicle): see ``OffboardLink.release``."""
        if self._offboard is not None:
            await self._offboard.release()

    async def send_setpoint(
        self, position: Vector3, velocity: Vector3, acceleration: Vector3, yaw_deg: float
    ) -> None:
        """Hand one setpoint to MAVSDK on the event loop thread (``OffboardLink``)."""
        await need(self._offboard).send_setpoint(position, velocity, acceleration, yaw_deg)

    # -- raw MAVLink and parameters -------------------------------------------------------

    async def command_long(
        self, command: int, params: Sequence[float], target_component: int = 1
    ) -> CommandAck:
        """COMMAND_LONG through MavlinkDirect, waiting for its COMMAND_ACK."""
        return await need(self._raw).command_long(command, params, target_component)

    def mavlink_messages(self, name: str) -> AsyncIterator[MavlinkMessage]:
        """Every incoming MAVLink message called ``name`` (e.g. ``CAMERA_TRIGGER``)."""
        return need(self._raw).mavlink_messages(name)

    async def get_param_int(self, name: str) -> int:
        return await need(self._raw).get_param_int(name)

    async def get_param_float(self, name: str) -> float:
        return await need(self._raw).get_param_float(name)


__all__ = ["MavsdkVehicle", "route_mavsdk_logs"]
