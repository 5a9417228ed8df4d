"""Demo-survey twin: ``onboard daemon`` flies examples/survey_demo.json on PX4 v1.16 SITL
(``TRIG_MODE`` 1, camera backend mavlink-autopilot) and on the simulator (flying on
EKF2's estimate from SIH's noisy sensors, seeded) through the same code
(``twin_client.fly_demo``); ``onboard analyze``'s figures must agree within issue 10's
bands: tracking RMS / p95 / max (position vs setpoint), the largest picture-to-viewpoint
distance (horizontal) and the flown time.

The planner and the triggers change on other branches, so no absolute figure is fixed
here: both sides fly the same daemon code of this tree, measured in this run, both
under SCHED_RR when root (``twin_client.realtime_scheduling``). Measured on this tree
(16 Dec, demo survey after the planner's speed cap), tracking RMS / p95 / max, picture
max / mean, flown time: PX4 0.742 / 1.325 / 1.698 m, 0.765 / 0.308 m, 72.51 s (another
run 0.582 / 0.959 / 1.393 m, 0.653 / 0.268 m, 72.33 s); the simulator (seed 1234)
0.554 / 1.138 / 1.796 m, 1.127 / 0.256 m, 72.39 s (its largest picture error at
viewpoint 19, a lane's last: the estimate had wandered 0.9 m across the lane just
before the turn). With EKF2's heading error modelled (onboard.sim.ins_filter; same
day, later): PX4 0.624 / 0.934 / 1.238 m, 0.620 / 0.242 m, 71.55 s; the simulator
0.497 / 0.814 / 1.075 m, 0.711 / 0.343 m, 72.43 s; with the one navigation filter
(attitude error and accelerometer bias): PX4 0.618 / 1.001 / 1.139 m, 0.715 / 0.245 m,
71.31 s; the simulator 0.493 / 0.839 / 1.025 m, 0.641 / 0.335 m, 72.42 s. With PX4's
hover-thrust estimator modelled (onboard.sim.hover_thrust; 17 Dec, the survey as planned
today): PX4 0.651 / 0.992 / 1.094 m, 0.800 / 0.281 m, 76.44 s; the simulator 0.554 / 0.948 /
1.139 m, 0.694 / 0.310 m, 76.89 s (the day before, without it: PX4 0.678 / 1.107 / 1.318 m,
picture max 1.008 m; the simulator 0.483 / 0.882 / 1.086 m, 0.679 m, outside the band).
"""

from __future__ import annotations

import socket
from pathlib import Path

import pytest
from twin_client import demo_figures, fly_demo, realtime_scheduling

from onboard.sim import SimParams, SimulatedAutopilot
from onboard.sim.manoeuvres import within_band

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1500)]

COMPARED = ("rms_m", "p95_m", "max_m", "picture_max_h_m", "flown_time_s")
SIM_NOISE_SEED = 1234


@pytest.fixture(scope="module")
def px4_demo(px4_build: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, float]:
    from onboard.testing.px4_sitl import Px4Sitl

    out = tmp_path_factory.mktemp("px4-demo")
    with realtime_scheduling(), Px4Sitl(px4_build, params={"TRIG_MODE": 1}) as px4:
        return demo_figures(fly_demo(f"udpin://127.0.0.1:{px4.mavlink_port}", out))


@pytest.fixture(scope="module")
def sim_demo(tmp_path_factory: pytest.TempPathFactory) -> dict[str, float]:
    out = tmp_path_factory.mktemp("sim-demo")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port = int(sock.getsockname()[1])
    sim = SimulatedAutopilot(
        SimParams(sensor_noise_seed=SIM_NOISE_SEED),
        local_port=0,
        target=("127.0.0.1", port),
        boot_params={"TRIG_MODE": 1},
    )
    with realtime_scheduling(), sim:
        return demo_figures(fly_demo(f"udpin://127.0.0.1:{port}", out))


def test_demo_survey_flies_like_px4(px4_demo: dict[str, float], sim_demo: dict[str, float]) -> None:
    table = "\n".join(f"  {k:18s} PX4 {px4_demo[k]:7.3f}  sim {sim_demo[k]:7.3f}" for k in px4_demo)
    print(table)
    assert px4_demo["pictures"] == sim_demo["pictures"], table
    outside = [k for k in COMPARED if not within_band(sim_demo[k], px4_demo[k])]
    assert not outside, f"demo survey: outside the band on {outside}\n{table}"
