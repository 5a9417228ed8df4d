"""Twin test: the same client flies the same manoeuvres on PX4 v1.16 SITL and on the
simulator, measuring both in this run; the simulator must land inside issue 10's bands
(25 % of PX4's figure, or 0.2 m where PX4's is under 0.8 m) on tracking RMS, p95, max
(horizontal) and flown time.

PX4's figures measured on this machine (SIH quadrotor, default parameters), see the
``PX4_V116_MEASURED`` table in onboard.sim.manoeuvres; every run measures them afresh and
compares with that run. The simulator flies on EKF2's estimate from SIH's noisy sensors
(onboard.sim.estimator, seeded): PX4's ulog showed the client's figures equal to PX4's
own and the telemetry 3-4 ms behind PX4's samples, so the run-to-run spread and the late
settling (flown time) come from the estimate, not from the link.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from twin_client import FAILURES, TwinFlight, fly_all, realtime_scheduling

from onboard.sim import SimParams, SimulatedAutopilot
from onboard.sim.manoeuvres import twin_manoeuvres, within_band

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

COMPARED = ("rms_h_m", "p95_h_m", "max_h_m", "flown_time_s")
# PX4 SITL runs SIH in lockstep: on a loaded machine its clock runs slow and the
# wall-clock setpoint stream becomes, in PX4's time, a faster manoeuvre. Measured here at
# load averages of 8-10 on 2 cores: 0.983-0.988x real time. Below 0.97 a run says
# nothing about the model; it fails with that reason instead.
MIN_SPEED_FACTOR = 0.97
NAMES = [m.name for m in twin_manoeuvres()]
SIM_NOISE_SEED = 1234  # SIH's own srand(1234)


def _fly(url: str) -> dict[str, TwinFlight]:
    flights = {f.name: f for f in asyncio.run(fly_all(url))}
    _failures[url] = dict(FAILURES)
    return flights


_failures: dict[str, dict[str, str]] = {}


@pytest.fixture(scope="module")
def px4_flights(px4_build: Path) -> dict[str, TwinFlight]:
    from onboard.testing.px4_sitl import Px4Sitl

    with realtime_scheduling(), Px4Sitl(px4_build) as px4:
        return _fly(px4.mavsdk_url)


@pytest.fixture(scope="module")
def sim_flights() -> dict[str, TwinFlight]:
    from sim_fixtures import free_udp_port

    # Flown on EKF2's estimate from SIH's noisy sensors, as PX4 SITL flies (seeded).
    params = SimParams(sensor_noise_seed=SIM_NOISE_SEED)
    sim = SimulatedAutopilot(params, local_port=0, target=("127.0.0.1", free_udp_port()))
    with realtime_scheduling(), sim:
        return _fly(sim.mavsdk_url.replace("127.0.0.1", "0.0.0.0"))


@pytest.mark.parametrize("name", NAMES)
def test_simulator_flies_like_px4(
    name: str, px4_flights: dict[str, TwinFlight], sim_flights: dict[str, TwinFlight]
) -> None:
    for flights, what in ((px4_flights, "PX4"), (sim_flights, "simulator")):
        if name not in flights:
            failed = {k: v for f in _failures.values() for k, v in f.items()}
            pytest.fail(f"{name} never completed on {what}: {failed.get(name)}")
    factor = px4_flights[name].speed_factor
    if not factor >= MIN_SPEED_FACTOR:
        pytest.fail(f"{name}: PX4 SITL ran at {factor:.3f}x real time (machine loaded): no twin")
    px4, sim = px4_flights[name].figures, sim_flights[name].figures
    table = "\n".join(f"  {k:14s} PX4 {px4[k]:7.3f}  sim {sim[k]:7.3f}" for k in px4)
    print(f"{name}\n{table}")
    outside = [k for k in COMPARED if not within_band(sim[k], px4[k])]
    assert not outside, f"{name}: outside the band on {outside}\n{table}"
