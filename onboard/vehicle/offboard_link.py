"""The offboard side of the link: start OFFBOARD, hand setpoints to MAVSDK, and end
MAVSDK's own re-sending of the last one (which would otherwise outlive us)."""

from __future__ import annotations

import asyncio
from typing import Any

from mavsdk.asyncio.plugins.offboard import (
    AccelerationNed,
    OffboardAsync,
    OffboardError,
    OffboardResult,
    PositionNedYaw,
    VelocityNedYaw,
)

from onboard.vehicle.mavsdk_calls import bounded_call, need, result_name
from onboard.vehicle.protocol import OffboardRefused, SetpointError, Vector3


class OffboardLink:
    """MAVSDK's Offboard plugin for one system, replaceable to stop its re-sending."""

    def __init__(self, system: Any, command_timeout_s: float) -> None:
        # ``system`` is MAVSDK's untyped System handle.
        self._system = system
        self._timeout_s = command_timeout_s
        self._plugin: OffboardAsync | None = OffboardAsync(system)

    async def start(self) -> None:
        offboard = need(self._plugin)
        await bounded_call(
            "offboard start", offboard.start, self._timeout_s, refused=OffboardRefused
        )

    async def release(self) -> None:
        """Stop MAVSDK's re-sending of the last setpoint *without* commanding a mode.

        When a pilot (or PX4's failsafe) has taken the vehicle out of OFFBOARD, commanding
        HOLD would fight them, yet MAVSDK keeps re-sending our last setpoint at 20 Hz (it
        does not stop on its own when the heartbeat leaves OFFBOARD, as measured with 4.1).
        Destroying the Offboard plugin ends that re-sending; a fresh one takes its place.
        """
        old = self._plugin
        if old is None:
            return
        self._plugin = None
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, old.destroy)
        self._plugin = OffboardAsync(self._system)

    async def send_setpoint(
        self, position: Vector3, velocity: Vector3, acceleration: Vector3, yaw_deg: float
    ) -> None:
        """Hand one setpoint to MAVSDK, on the calling (event loop) thread.

        MAVSDK's asyncio wrapper runs every call through the loop's default thread pool.
        Measured on PX4 SITL, that hop alone held setpoints back by 40-70 ms with the loop
        itself idle: the pool thread must win the GIL from MAVSDK's telemetry callback
        threads, then hand the result back through ``call_soon_threadsafe``. The native
        call only stores the setpoint and queues one MAVLink message (it never waits for
        the autopilot) and releases the GIL while it runs, so it is made here directly.
        """
        offboard = need(self._plugin)
        n, e, d = position
        vn, ve, vd = velocity
        an, ae, ad = acceleration
        setpoint = (
            PositionNedYaw(n, e, d, yaw_deg),
            VelocityNedYaw(vn, ve, vd, yaw_deg),
            AccelerationNed(an, ae, ad),
        )
        native = getattr(offboard, "_plugin", None)  # the ctypes plugin under the wrapper
        try:
            if native is not None:
                native.set_position_velocity_acceleration_ned(*setpoint)
            else:  # a MAVSDK without it: the wrapper's thread-pool path
                await offboard.set_position_velocity_acceleration_ned(*setpoint)
        except OffboardError as error:
            if error.result == OffboardResult.CONNECTION_ERROR:
                raise SetpointError(f"setpoint not sent: {error.result.name}") from None
            raise SetpointError(f"setpoint refused: {result_name(error)}") from None
