"""The state table: every allowed edge, every refused edge, abort from every airborne
state, and the daemon's answer to a refused edge (a commanded hold, never silence)."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
from mission_fakes import request, rig

from onboard.mission.planner import PlanningJob
from onboard.mission.states import (
    AIRBORNE,
    ALLOWED,
    MissionState,
    TransitionRefused,
    check_transition,
)
from onboard.vehicle.protocol import FlightMode

S = MissionState
EDGES = sorted((a, b) for a, targets in ALLOWED.items() for b in targets)
REFUSED = sorted((a, b) for a, b in itertools.product(S, S) if a != b and b not in ALLOWED[a])


def test_the_table_is_the_readme_diagram() -> None:
    happy = [
        S.IDLE,
        S.PLANNING,
        S.READY,
        S.PREFLIGHT,
        S.ARMING,
        S.TAKEOFF,
        S.SURVEY,
        S.FINISHING,
        S.IDLE,
    ]
    assert all(b in ALLOWED[a] for a, b in itertools.pairwise(happy))
    assert set(ALLOWED) == set(S)
    assert len(EDGES) == 21 and len(EDGES) + len(REFUSED) == len(S) * (len(S) - 1)


@pytest.mark.parametrize(("from_state", "to_state"), EDGES, ids=lambda s: s.value)
def test_every_allowed_edge_is_taken(from_state: MissionState, to_state: MissionState) -> None:
    assert check_transition(from_state, to_state) is True


@pytest.mark.parametrize(("from_state", "to_state"), REFUSED, ids=lambda s: s.value)
def test_every_other_edge_is_refused_naming_both_ends(
    from_state: MissionState, to_state: MissionState
) -> None:
    with pytest.raises(TransitionRefused) as refused:
        check_transition(from_state, to_state)
    assert refused.value.from_state is from_state and refused.value.to_state is to_state
    allowed = ", ".join(sorted(s.value for s in ALLOWED[from_state]))
    assert str(refused.value) == (
        f"state transition {from_state.value} -> {to_state.value} refused "
        f"(from {from_state.value} only to {allowed})"
    )


@pytest.mark.parametrize("state", list(S), ids=lambda s: s.value)
def test_staying_put_is_no_edge(state: MissionState) -> None:
    assert check_transition(state, state) is False


@pytest.mark.parametrize("state", sorted(AIRBORNE | {S.ARMING}), ids=lambda s: s.value)
def test_abort_from_every_state_the_vehicle_may_fly_in(state: MissionState) -> None:
    """ABORTING is reachable from each (ABORTING itself stays), and none of them may drop
    to IDLE or back to the ground states without an end (except a finished survey)."""
    assert state == S.ABORTING or check_transition(state, S.ABORTING)
    for ground in (S.PLANNING, S.READY, S.PREFLIGHT, S.REJECTED):
        assert ground not in ALLOWED[state]
    if state not in (S.FINISHING, S.ABORTING):
        assert S.IDLE not in ALLOWED[state]


def test_every_state_has_a_way_back_to_idle() -> None:
    for start in S:
        seen, frontier = {start}, [start]
        while frontier:
            frontier = [b for a in frontier for b in ALLOWED[a] if b not in seen]
            seen.update(frontier)
        assert S.IDLE in seen, start


# -- the daemon's answer to a refused edge --------------------------------------------------


async def test_a_refused_edge_in_flight_is_said_and_ends_in_a_commanded_hold(
    tmp_path: Path,
) -> None:
    r = rig(tmp_path)
    assert (await r.daemon.on_survey(request(end_action="land"))).accepted
    await r.until(
        lambda: r.daemon.streamer is not None and r.daemon.streamer.tracking_started.is_set(),
        "tracked the plan",
    )
    with pytest.raises(TransitionRefused, match="SURVEY -> READY refused"):
        r.daemon.transition(S.READY, "a statement out of order")
    assert r.daemon.state is S.SURVEY  # the refused edge was not taken
    await r.finished()
    assert r.states[-3:] == ["SURVEY", "ABORTING", "IDLE"]
    assert r.daemon.last_error is not None and "SURVEY -> READY refused" in r.daemon.last_error
    errors = [e.message for e in r.bus.events if e.kind == "error"]
    assert any("SURVEY -> READY refused" in m and "ending the mission safely" in m for m in errors)
    assert r.vehicle.hold_commands  # the streamer's HOLD, then the end action
    assert r.vehicle.mode is FlightMode.LAND and not r.vehicle.in_air


async def test_a_refused_edge_inside_the_mission_task_takes_the_internal_error_path(
    tmp_path: Path,
) -> None:
    holder: list[object] = []

    async def out_of_order(job: PlanningJob, time_limit_s: float) -> dict[str, object]:
        daemon = holder[0]
        daemon.transition(S.SURVEY, "planner skipping ahead")  # type: ignore[attr-defined]
        raise AssertionError("unreachable")

    r = rig(tmp_path, planner=out_of_order)  # type: ignore[arg-type]
    holder.append(r.daemon)
    assert (await r.daemon.on_survey(request())).accepted
    await r.finished()
    assert r.states == ["PLANNING", "IDLE"]
    assert r.daemon.last_error is not None
    assert r.daemon.last_error.startswith("internal error: state transition PLANNING -> SURVEY")
    assert not r.vehicle.armed and not r.vehicle.setpoints
