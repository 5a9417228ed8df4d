"""Shared test configuration.

Hypothesis runs a fixed profile so CI is reproducible and bounded in time.
"""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci",
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


# -- parallel (pytest-xdist) and random order (pytest-random-order) ------------------------
#
# `make test` runs the suite twice over: every test but the `realtime` ones on xdist workers
# (`--dist loadgroup`), then the `realtime` ones alone, serially; both in random order.

#: Tests (node-id prefixes) that assert the wall-clock beat of a live 50 Hz stream: its p99
#: period, its rate within 5 %. Other workers' CPU load shows up in them (measured: p99
#: 37 ms, 45.9 Hz with 4 workers), so they run in the serial pass only.
REALTIME_TESTS = (
    "tests/test_faults.py::test_query_flood_and_a_vanishing_ground_station_leave_the_flight_alone",
    "tests/test_analysis.py::",  # one live flight (module fixture), its stream health measured
    # silence noticed within 0.1 s of the 0.4 s telemetry timeout (measured 0.62 s with four
    # workers on a machine already loaded)
    "tests/test_faults.py::test_link_loss_stops_the_stream_for_good_and_holds_when_the_link",
    # a whole survey streamed and triggered; a 1 s stall of its loop (seen with four
    # workers on a loaded machine) is, rightly, a stopped stream
    "tests/test_vehicle_sim.py::test_flies_a_planned_lawnmower_with_one_trigger_per_viewpoint",
)


def _module_scoped(item: pytest.Item) -> bool:
    """Whether the test uses a fixture it shares with its module (a simulator, a plan)."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    return any(
        definition.scope == "module"
        for definitions in info.name2fixturedefs.values()
        for definition in definitions
    )


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.nodeid.startswith(REALTIME_TESTS):
            item.add_marker(pytest.mark.realtime)
        # A module fixture is built once per worker that runs one of its tests: keep such a
        # module on one worker (a shared simulator is booted once, not once per worker).
        if _module_scoped(item) and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.module.__name__ if item.module else ""))
