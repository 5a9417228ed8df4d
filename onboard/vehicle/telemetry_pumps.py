"""MAVSDK's telemetry streams, one pump task each, kept as one :class:`TelemetrySnapshot`
(read by the streamer's stop rules and the camera triggers without awaiting) and fanned
out to any number of async iterators; plus health, home and the autopilot's STATUSTEXT.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
from collections.abc import AsyncGenerator, AsyncIterator, Callable
from typing import Any

from mavsdk.asyncio.plugins import telemetry as mt
from mavsdk.asyncio.plugins.telemetry import FlightMode as MavsdkFlightMode
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from onboard.vehicle.custom_mode import flight_mode_of
from onboard.vehicle.protocol import (
    Clock,
    FlightMode,
    Health,
    MavlinkMessage,
    StatusText,
    TelemetrySnapshot,
)

log = logging.getLogger("onboard.vehicle.link")

#: MAVSDK's telemetry flight mode -> ours (same PX4 names).
FLIGHT_MODES: dict[MavsdkFlightMode, FlightMode] = {
    MavsdkFlightMode[m.value]: m for m in FlightMode if m.value in MavsdkFlightMode.__members__
}

_QUEUE_DEPTH = 256
#: While CURRENT_MODE came this recently, HEARTBEAT's mode is not taken: MAVSDK hands over a
#: heartbeat sent just before a mode change after the CURRENT_MODE that reports the change
#: (two plugins, two queues), and the old mode must not come back for a moment. PX4 sends
#: CURRENT_MODE at least every 0.5 s (Commander publishes vehicle_status at 2 Hz, and on
#: every change), so a link that stops sending it falls back to HEARTBEAT within 1.5 s.
MODE_REPORT_FRESH_S = 1.5
_STATUS_KEPT = 20

# MAVSDK's telemetry classes (``mt.*``) ship no type information: Any to mypy.
Handler = Callable[[Any], None]


class TelemetryPumps:
    """The latest of every telemetry stream, and its subscribers (see the module docstring)."""

    def __init__(self, clock: Clock) -> None:
        self._clock = clock
        self.snapshot = TelemetrySnapshot()
        self.health: Health | None = None
        self.home_lla: tuple[float, float, float] | None = None
        self.health_changed = asyncio.Event()
        self.recent_status: list[StatusText] = []
        self._tasks: list[asyncio.Task[None]] = []
        self._mode_report_s: float | None = None  # the last CURRENT_MODE (monotonic)
        self._subscribers: dict[str, set[asyncio.Queue[Any]]] = {}

    def start(self, telemetry: TelemetryAsync) -> None:
        pumps: dict[str, tuple[Callable[[], AsyncGenerator[Any, None]], Handler]] = {
            "position_velocity": (telemetry.subscribe_position_velocity_ned, self._on_pv),
            "attitude": (telemetry.subscribe_attitude_euler, self._on_attitude),
            "flight_mode": (telemetry.subscribe_flight_mode, self._on_flight_mode),
            "armed": (telemetry.subscribe_armed, self._on_armed),
            "in_air": (telemetry.subscribe_in_air, self._on_in_air),
            "battery": (telemetry.subscribe_battery, self._on_battery),
            "position": (telemetry.subscribe_position, self._on_position),
            "health": (telemetry.subscribe_health, self._on_health),
            "home": (telemetry.subscribe_home, self._on_home),
            "status_text": (telemetry.subscribe_status_text, self._on_status_text),
        }
        for name, (subscribe, handler) in pumps.items():
            self._tasks.append(
                asyncio.create_task(_pump(name, subscribe, handler), name=f"mavsdk-{name}")
            )

    async def close(self) -> None:
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        self._tasks.clear()

    async def subscribe(self, stream: str) -> AsyncIterator[Any]:
        """Every item of ``stream`` from now on; a slow consumer loses the oldest."""
        queue: asyncio.Queue[Any] = asyncio.Queue(maxsize=_QUEUE_DEPTH)
        self._subscribers.setdefault(stream, set()).add(queue)
        try:
            while True:
                yield await queue.get()
        finally:
            self._subscribers[stream].discard(queue)

    def status_detail(self, within_s: float = 3.0) -> str:
        """PX4 explains refusals in STATUSTEXT ("Preflight Fail: ..."): the recent ones."""
        now = self._clock.monotonic()
        texts = [s.text for s in self.recent_status if now - s.time_s <= within_s]
        return "; ".join(texts[-3:])

    def _update(self, **changes: Any) -> None:
        now = self._clock.monotonic()
        self.snapshot = dataclasses.replace(self.snapshot, last_telemetry_s=now, **changes)

    def _publish(self, stream: str, item: object) -> None:
        for queue in self._subscribers.get(stream, ()):
            if queue.full():
                queue.get_nowait()  # a slow consumer loses the oldest, never blocks the pump
            queue.put_nowait(item)

    # -- one handler per MAVSDK stream ----------------------------------------------------

    def _on_pv(self, pv: mt.PositionVelocityNed) -> None:
        position = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
        velocity = (pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s)
        now = self._clock.monotonic()
        self._update(position_ned=position, velocity_ned=velocity, position_time_s=now)
        self._publish("positions", self.snapshot)

    def _on_attitude(self, euler: mt.EulerAngle) -> None:
        attitude = (euler.roll_deg, euler.pitch_deg, euler.yaw_deg)
        self._update(attitude_euler_deg=attitude)
        self._publish("attitudes", attitude)

    def start_mode_reports(
        self, reports: Callable[[], AsyncGenerator[MavlinkMessage, None]]
    ) -> None:
        """Also take the flight mode from CURRENT_MODE (:mod:`onboard.vehicle.custom_mode`),
        which PX4 sends as the mode changes; HEARTBEAT's 1 Hz goes on beside it."""
        self._tasks.append(
            asyncio.create_task(
                _pump("current_mode", reports, self._on_current_mode), name="mavsdk-current-mode"
            )
        )

    def _on_current_mode(self, message: MavlinkMessage) -> None:
        custom = message.fields.get("custom_mode")
        if isinstance(custom, int) and not isinstance(custom, bool):
            self._mode_report_s = self._clock.monotonic()
            self._set_flight_mode(flight_mode_of(custom))

    def _on_flight_mode(self, mode: mt.FlightMode) -> None:
        reported = self._mode_report_s
        if reported is not None and self._clock.monotonic() - reported < MODE_REPORT_FRESH_S:
            self._update()
            return
        self._set_flight_mode(FLIGHT_MODES.get(mode, FlightMode.UNKNOWN))

    def _set_flight_mode(self, ours: FlightMode) -> None:
        if ours != self.snapshot.flight_mode:
            self._update(flight_mode=ours, flight_mode_time_s=self._clock.monotonic())
            self._publish("flight_modes", ours)
        else:
            self._update()

    def _on_armed(self, armed: bool) -> None:
        self._update(armed=bool(armed))
        self._publish("armed", bool(armed))

    def _on_in_air(self, in_air: bool) -> None:
        self._update(in_air=bool(in_air))

    def _on_battery(self, battery: mt.Battery) -> None:
        self._update(battery_percent=battery.remaining_percent, battery_voltage_v=battery.voltage_v)
        self._publish("batteries", battery.remaining_percent)

    def _on_position(self, position: mt.Position) -> None:
        self._update(relative_altitude_m=position.relative_altitude_m)

    def _on_health(self, health: mt.Health) -> None:
        self.health = Health(
            local_position_ok=bool(health.is_local_position_ok),
            global_position_ok=bool(health.is_global_position_ok),
            home_position_ok=bool(health.is_home_position_ok),
            armable=bool(health.is_armable),
        )
        self.health_changed.set()

    def _on_home(self, home: mt.Position) -> None:
        lla = (home.latitude_deg, home.longitude_deg, home.absolute_altitude_m)
        if all(math.isfinite(v) for v in lla):
            self.home_lla = (float(lla[0]), float(lla[1]), float(lla[2]))
            self.health_changed.set()

    def _on_status_text(self, status: mt.StatusText) -> None:
        text = StatusText(
            severity=getattr(status.type, "name", str(status.type)),
            text=str(status.text),
            time_s=self._clock.monotonic(),
        )
        self.recent_status = [*self.recent_status[-(_STATUS_KEPT - 1) :], text]
        log.info("autopilot: [%s] %s", text.severity, text.text)
        self._publish("status_texts", text)


async def _pump(
    name: str, subscribe: Callable[[], AsyncGenerator[Any, None]], handler: Handler
) -> None:
    stream = subscribe()
    try:
        async for item in stream:
            try:
                handler(item)
            except Exception:
                log.exception("telemetry handler %s failed", name)
    finally:
        await stream.aclose()
