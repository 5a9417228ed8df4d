"""The estimate the simulated vehicle flies on: EKF2 on SIH's noisy sensors.

PX4 v1.16 SITL measured here (ulog of a twin flight, vehicle_local_position against
vehicle_local_position_groundtruth, hovering at 10 m): horizontal estimate error
0.19 m RMS (0.23-0.27 m at 0.3-10 m/s), horizontal velocity error 0.28 m/s RMS
(x 0.18, y 0.21), slowly varying (a 1 s moving average keeps 0.17 of x's 0.18 m/s),
the estimate aligned with the truth at 0 ms (0.115 m RMS at 0 ms, 0.149 m at 20 ms),
the estimated tilt 0.5 deg off the true one in a 10 m/s dash; hovering, the estimate
wandered about 0.5 m and the true vehicle about 0.75 m from the held point. The model
(seeds 1234, 1-4, 30 s): 0.12-0.28 m, 0.18-0.38 m/s, estimate 0.38-0.77 m and truth
0.55-1.23 m from the held point. The bands below hold PX4's figures and one seed's.
"""

from __future__ import annotations

import math

import pytest

from onboard.sim.estimator import GnssInsEstimator
from onboard.sim.offline import hovering
from onboard.sim.params import SimParams
from onboard.sim.physics import Setpoint

DT = 0.004
HOLD = Setpoint((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def _hover(seed: int, seconds: float = 30.0) -> list[tuple[tuple[float, ...], ...]]:
    mc = hovering((0.0, 0.0, -10.0), noise_seed=seed)
    out = []
    for _ in range(round(seconds / DT)):
        mc.step(HOLD, 0.0, DT, True)
        out.append((mc.position, mc.velocity, mc.body.position, mc.body.velocity))
    return out


def test_hover_estimate_wanders_like_px4s() -> None:
    rows = _hover(1234)[250:]  # after the first second
    pos_err = [math.hypot(e[0] - t[0], e[1] - t[1]) for e, _v, t, _tv in rows]
    vel_err = [math.hypot(v[0] - tv[0], v[1] - tv[1]) for _e, v, _t, tv in rows]
    rms_p = math.sqrt(sum(x * x for x in pos_err) / len(pos_err))
    rms_v = math.sqrt(sum(x * x for x in vel_err) / len(vel_err))
    assert 0.1 <= rms_p <= 0.35, rms_p  # PX4: 0.19 m
    assert 0.15 <= rms_v <= 0.4, rms_v  # PX4: 0.28 m/s
    # The controller holds the estimate, so the estimate stays near the held point
    # while the true vehicle wanders with the estimate's error.
    held = max(math.hypot(e[0], e[1]) for e, _v, _t, _tv in rows)
    truth = max(math.hypot(t[0], t[1]) for _e, _v, t, _tv in rows)
    assert held < 0.9 and 0.2 < truth < 1.5, (held, truth)


def test_noise_is_seeded() -> None:
    a, b, c = _hover(7, 3.0), _hover(7, 3.0), _hover(8, 3.0)
    assert a == b
    assert a != c


def test_no_estimator_flies_the_truth() -> None:
    mc = hovering((0.0, 0.0, -10.0))
    for _ in range(250):
        mc.step(HOLD, 0.0, DT, True)
    assert mc.position == mc.body.position


def test_gps_fusion_pulls_a_wrong_estimate_back() -> None:
    est = GnssInsEstimator(seed=1)
    est.reset((5.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # 5 m off the truth at the origin
    for _ in range(round(20.0 / DT)):
        est.step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), DT)
    assert abs(est.position[0]) < 0.5


def test_bad_seed_is_refused() -> None:
    with pytest.raises(ValueError, match="sensor_noise_seed"):
        SimParams(sensor_noise_seed="x")  # type: ignore[arg-type]
