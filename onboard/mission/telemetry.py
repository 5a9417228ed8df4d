"""Vehicle telemetry -> the mission recording and the ground link, for the daemon's life.

Five pumps, one per vehicle stream, under one supervisor: a pump that fails cancels the
others and the error reaches the service, which ends the mission safely.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import msgspec
import numpy as np

from onboard.comms.messages import (
    AttitudeRecord,
    BatteryRecord,
    FlightModeRecord,
    PositionVelocityNedRecord,
    Telemetry,
)
from onboard.mission.ports import Bus, Clock
from onboard.mission.records import finite3, finite_or_none
from onboard.mission.supervise import supervise
from onboard.record import foxglove
from onboard.survey.geo import ned_to_geodetic
from onboard.vehicle.protocol import TelemetrySnapshot, Vector3, Vehicle

RecordSink = Callable[[msgspec.Struct], None]

#: MAVLink STATUSTEXT severities as Foxglove log levels
STATUS_TEXT_LEVEL = {
    "EMERGENCY": "fatal",
    "ALERT": "fatal",
    "CRITICAL": "error",
    "ERROR": "error",
    "WARNING": "warning",
    "NOTICE": "info",
    "INFO": "info",
}


class TelemetryPumps:
    def __init__(self, vehicle: Vehicle, bus: Bus, clock: Clock, record: RecordSink) -> None:
        self.vehicle = vehicle
        self.bus = bus
        self.clock = clock
        self.record = record

    async def run(self) -> None:
        await supervise(
            self._positions(),
            self._attitudes(),
            self._batteries(),
            self._modes(),
            self._status_texts(),
        )

    def lla(self, position_ned: Vector3) -> Vector3 | None:
        """``position_ned`` on the map, about the autopilot's home (None before it is known)."""
        home = self.vehicle.home_lla
        if home is None or not all(math.isfinite(v) for v in position_ned):
            return None
        lat, lon, alt = ned_to_geodetic(np.asarray(position_ned), home)
        return float(lat), float(lon), float(alt)

    async def _positions(self) -> None:
        async for snap in self.vehicle.positions():
            now, now_ns = self.clock.wall(), self.clock.wall_ns()
            self.record(
                PositionVelocityNedRecord(
                    time=now, position_ned=snap.position_ned, velocity_ned=snap.velocity_ned
                )
            )
            attitude = foxglove.quaternion_from_euler_deg(*snap.attitude_euler_deg)
            pose = foxglove.pose(now_ns, snap.position_ned, attitude)
            if pose is not None:
                self.record(pose)
            lla = self.lla(snap.position_ned)
            if lla is not None:
                fix = foxglove.location(now_ns, *lla)
                if fix is not None:
                    self.record(fix)
            self.bus.publish_telemetry(_telemetry(now, snap, lla))

    async def _attitudes(self) -> None:
        async for roll, pitch, yaw in self.vehicle.attitudes():
            self.record(
                AttitudeRecord(time=self.clock.wall(), roll_deg=roll, pitch_deg=pitch, yaw_deg=yaw)
            )

    async def _batteries(self) -> None:
        async for percent in self.vehicle.batteries():
            self.record(
                BatteryRecord(
                    time=self.clock.wall(),
                    remaining_percent=finite_or_none(percent),
                    voltage_v=finite_or_none(self.vehicle.telemetry.battery_voltage_v),
                )
            )

    async def _modes(self) -> None:
        async for mode in self.vehicle.flight_modes():
            snap = self.vehicle.telemetry
            self.record(
                FlightModeRecord(
                    time=self.clock.wall(),
                    flight_mode=mode.value,
                    armed=snap.armed,
                    in_air=snap.in_air,
                )
            )

    async def _status_texts(self) -> None:
        async for text in self.vehicle.status_texts():
            level = STATUS_TEXT_LEVEL.get(text.severity, "debug")
            self.record(foxglove.log(self.clock.wall_ns(), level, text.text, name="px4"))


def _telemetry(now: float, snap: TelemetrySnapshot, lla: Vector3 | None) -> Telemetry:
    return Telemetry(
        time=now,
        position_ned=finite3(snap.position_ned),
        velocity_ned=finite3(snap.velocity_ned),
        latitude_deg=lla[0] if lla else None,
        longitude_deg=lla[1] if lla else None,
        absolute_altitude_m=lla[2] if lla else None,
        battery_percent=finite_or_none(snap.battery_percent),
        flight_mode=snap.flight_mode.value,
        armed=snap.armed,
        in_air=snap.in_air,
    )
