"""The MCAP topics issue 5 names as a contract, written once for the tests that check them.

Kept apart from ``onboard/record/channels.py`` on purpose: the tests compare the
implementation against this list, not against itself.
"""

from __future__ import annotations

MCAP_CONTRACT_TOPICS: tuple[str, ...] = (
    "/survey/request",
    "/survey/viewpoints",
    "/survey/plan",
    "/setpoint",
    "/telemetry/position_velocity_ned",
    "/telemetry/attitude",
    "/telemetry/battery",
    "/telemetry/flight_mode",
    "/camera/trigger",
    "/camera/feedback",
    "/state",
    "/log",
    "/pose",
    "/location",
    "/path/planned",
)
