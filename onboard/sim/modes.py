"""PX4 flight modes as they travel in HEARTBEAT.custom_mode (``main << 16 | sub << 24``)."""

from __future__ import annotations

# name -> (main mode, sub mode); names are PX4's (MAVSDK calls AUTO_LOITER "HOLD").
PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "READY": (4, 1),
    "TAKEOFF": (4, 2),
    "HOLD": (4, 3),
    "MISSION": (4, 4),
    "RTL": (4, 5),
    "LAND": (4, 6),
    "FOLLOW_ME": (4, 8),
    "PRECLAND": (4, 9),
    "ACRO": (5, 0),
    "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
}

# Modes the simulator flies; the others are refused like an unsupported request.
FLOWN_MODES = frozenset({"POSCTL", "TAKEOFF", "HOLD", "RTL", "LAND", "OFFBOARD"})

# Modes PX4 will not arm in (mode_requirements.cpp: mode_req_prevent_arming); a user's
# choice of one of them is not the mode taken again after disarming.
PREVENT_ARMING = frozenset({"LAND", "RTL"})

# COM_OBL_RC_ACT (offboard loss with RC... and, in v1.16, also without) -> mode name.
OFFBOARD_LOSS_ACTIONS: dict[int, str] = {
    0: "POSCTL",
    1: "POSCTL",  # Altitude mode: flown as position mode (no pilot input in the sim)
    2: "POSCTL",  # Manual: flown as position mode
    3: "RTL",
    4: "LAND",
    5: "HOLD",
}

# base_mode PX4 reports: CUSTOM_MODE_ENABLED | AUTO | GUIDED | STABILIZE = 29, +128 armed.
BASE_MODE_DISARMED = 29
MAV_MODE_FLAG_SAFETY_ARMED = 128


def custom_mode(name: str) -> int:
    main, sub = PX4_MODES[name]
    return (main << 16) | (sub << 24)


def mode_from_custom(main: int, sub: int) -> str | None:
    """Mode name for a DO_SET_MODE (main, sub), or ``None``.

    Only AUTO has sub modes that matter; for the others PX4 ignores the sub mode. A bare
    AUTO (4, 0) names no mode.
    """
    for name, (m, s) in PX4_MODES.items():
        if m == main and (s == sub or (main != 4 and sub == 0)):
            return name
    if main != 4:
        for name, (m, _s) in PX4_MODES.items():
            if m == main:
                return name
    return None
