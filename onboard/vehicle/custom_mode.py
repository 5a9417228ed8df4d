"""PX4's flight mode from a ``custom_mode`` word (``main << 16 | sub << 24``), the form it
takes in CURRENT_MODE, which PX4 sends as soon as the mode changes (HEARTBEAT, which MAVSDK
reads, comes at a fixed 1 Hz)."""

from __future__ import annotations

from onboard.vehicle.protocol import FlightMode

# PX4's main modes (px4_custom_mode.h) and, in AUTO, its sub modes, in MAVSDK's names
_MAIN_MODES: dict[int, FlightMode] = {
    1: FlightMode.MANUAL,
    2: FlightMode.ALTCTL,
    3: FlightMode.POSCTL,
    5: FlightMode.ACRO,
    6: FlightMode.OFFBOARD,
    7: FlightMode.STABILIZED,
    8: FlightMode.RATTITUDE,
}
_AUTO = 4
_AUTO_SUB_MODES: dict[int, FlightMode] = {
    1: FlightMode.READY,
    2: FlightMode.TAKEOFF,
    3: FlightMode.HOLD,  # AUTO_LOITER
    4: FlightMode.MISSION,
    5: FlightMode.RETURN_TO_LAUNCH,
    6: FlightMode.LAND,
    8: FlightMode.FOLLOW_ME,  # AUTO_FOLLOW_TARGET
    9: FlightMode.LAND,  # AUTO_PRECLAND, as MAVSDK reports it
}


def flight_mode_of(custom_mode: int) -> FlightMode:
    """The mode MAVSDK would report for this ``custom_mode``; UNKNOWN for others."""
    main = (custom_mode >> 16) & 0xFF
    if main == _AUTO:
        return _AUTO_SUB_MODES.get((custom_mode >> 24) & 0xFF, FlightMode.UNKNOWN)
    return _MAIN_MODES.get(main, FlightMode.UNKNOWN)
