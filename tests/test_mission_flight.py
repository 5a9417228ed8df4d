"""The mission's safety paths against the fakes, in virtual time (no simulator, no solver)."""

from __future__ import annotations

from pathlib import Path

from mission_fakes import request, rig

from onboard.mission.states import MissionState
from onboard.vehicle.protocol import FlightMode


async def test_a_whole_survey_flies_to_its_end_action(tmp_path: Path) -> None:
    r = rig(tmp_path)
    assert (await r.daemon.on_survey(request())).accepted
    await r.finished()
    assert r.states == [
        "PLANNING",
        "READY",
        "PREFLIGHT",
        "ARMING",
        "TAKEOFF",
        "SURVEY",
        "FINISHING",
        "IDLE",
    ], r.daemon.last_error
    assert r.daemon.last_error is None
    assert r.vehicle.mode is FlightMode.HOLD and r.vehicle.offboard_starts
