"""EKF2's heading error in the simulator's estimate (onboard.sim.ins_filter).

Measured on PX4 v1.16 SITL (ulogs of five twin and demo flights, vehicle_attitude
against vehicle_attitude_groundtruth): right after the in-flight magnetometer alignment
the heading is 1-2 deg off while EKF2's own sigma (estimator_states.covariances[2]) is
9-12 deg; hovering at a fixed heading the error holds; each acceleration moves it by
several degrees (6 deg RMS over a flight, up to 14-15 deg, rate 1.3-1.8 deg/s RMS), and
EKF2's sigma falls to 0.7-3 deg over the twin flight. A 3 m/s ramp at 10 deg then puts
0.5 m/s of false velocity across the track.
"""

from __future__ import annotations

import math

import numpy as np

from onboard.sim.estimator import GnssInsEstimator
from onboard.sim.ins_filter import BX, BY, POSITION, RD, RE, VE, VELOCITY, VN, InsFilter
from onboard.sim.manoeuvres import twin_manoeuvres
from onboard.sim.offline import hovering
from onboard.sim.physics import Setpoint

DT = 0.004
R_POS, R_VEL = 0.81, 0.16  # EKF2's GNSS variances on SIH's reported accuracies
Q_VV, Q_TT = (0.35 * 0.01) ** 2 * 0.4, (0.015 * 0.01) ** 2 * 0.4


def _filter(psi_deg: float, sigma_deg: float) -> InsFilter:
    h = InsFilter.at_rest(0.1)
    h.set_heading(math.radians(psi_deg), math.radians(sigma_deg) ** 2)
    return h


def _fly(h: InsFilter, acc: tuple[float, float, float], seconds: float, fuse: bool) -> None:
    for k in range(round(seconds / DT)):
        h.predict(acc, DT, (Q_VV, Q_TT, Q_TT, 0.0))
        if fuse and k % round(0.125 / DT) == 0:
            for i in range(3):
                h.fuse(POSITION[i], float(h.x[POSITION[i]]), R_POS)
                h.fuse(VELOCITY[i], float(h.x[VELOCITY[i]]), R_VEL)


def test_a_heading_error_turns_an_acceleration_across_the_track() -> None:
    h = _filter(10.0, 10.0)
    _fly(h, (3.0, 0.0, 0.0), 1.0, fuse=False)
    assert abs(h.x[VN] - 3.0) < 1e-6
    assert 0.5 < h.x[VE] < 0.55  # 3 m/s * sin(10 deg)


def test_hovering_leaves_the_heading_unobserved_accelerating_observes_it() -> None:
    h = _filter(0.0, 10.5)
    _fly(h, (0.0, 0.0, 0.0), 10.0, fuse=True)
    hover_sigma = math.degrees(math.sqrt(h.cov[RD, RD]))
    assert 10.4 < hover_sigma < 10.7, hover_sigma  # only the gyro process noise adds
    _fly(h, (3.0, 0.0, 0.0), 1.0, fuse=True)
    _fly(h, (0.0, 0.0, 0.0), 2.0, fuse=True)
    ramp_sigma = math.degrees(math.sqrt(h.cov[RD, RD]))
    assert ramp_sigma < 0.6 * hover_sigma, ramp_sigma


def _line_heading(seed: int) -> tuple[list[float], float]:
    """Fly the smooth 3 m/s line from a hover; heading error (deg) every 0.1 s and the
    filter's sigma (deg) at the end."""
    line = twin_manoeuvres()[0].at_origin((0.0, 0.0, -10.0))
    mc = hovering((0.0, 0.0, -10.0), noise_seed=seed)
    errors: list[float] = []
    for k in range(round((line.duration + 3.0) / DT)):
        s = line.sample(max(0.0, k * DT - 3.0))
        mc.step(Setpoint(s.position, s.velocity, s.acceleration), 0.0, DT, True)
        if k % 25 == 0 and mc.estimator is not None:
            errors.append(math.degrees(mc.estimator.yaw_error))
    assert mc.estimator is not None
    return errors, math.degrees(mc.estimator.yaw_sigma)


def test_the_heading_error_moves_with_the_manoeuvre_like_ekf2s() -> None:
    runs = [_line_heading(seed) for seed in (1, 2, 3)]
    for errors, sigma in runs:
        assert abs(errors[0]) < 6.0, errors[0]  # aligned: 1.5 deg RMS
        assert 0.3 < sigma < 6.0, sigma  # PX4: 0.7-3 deg after the flight's ramps
        # PX4: 1.3-1.8 deg/s RMS over 0.1 s across whole flights (hovers included;
        # vehicle_attitude is EKF2's output predictor, which spreads each correction over a
        # few samples, the model applies it at once). The model on this line alone, seeds
        # 1-3: 2.2-4.4 deg/s, faster than PX4.
        rate = np.diff(errors) / 0.1
        assert 0.3 < math.sqrt(np.mean(rate * rate)) < 5.0, rate
    spread = [max(abs(e) for e in errors) for errors, _ in runs]
    assert 3.0 < max(spread) < 30.0, spread  # PX4: 8.6-15 deg over a flight
    rms = math.sqrt(np.mean([e * e for errors, _ in runs for e in errors]))
    assert 1.5 < rms < 12.0, rms  # PX4: 2.8-7.7 deg RMS over a flight


def _estimator_heading(seed: int) -> list[float]:
    est = GnssInsEstimator(seed=seed)
    out = []
    for k in range(500):
        accel = (3.0 if k < 250 else 0.0, 0.0, 0.0)
        est.step((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), accel, (1.0, 0.0, 0.0, 0.0), DT)
        out.append(est.yaw_error)
    return out


def test_the_heading_error_is_seeded() -> None:
    assert _estimator_heading(5) == _estimator_heading(5)
    assert _estimator_heading(5) != _estimator_heading(6)


def test_a_false_acceleration_is_taken_up_by_tilt_and_a_bias_within_ekf2s_limit() -> None:
    """GNSS sees the vehicle accelerate at 1 m/s^2 north that the IMU does not report:
    EKF2 explains it by tilt and accelerometer bias, the bias held at EKF2_ABL_LIM."""
    h = InsFilter.at_rest(0.1, bias_limit=0.4)
    h.set_accel_bias_variance(0.2**2)
    true_v = 0.0
    for k in range(round(10.0 / DT)):
        h.predict((0.0, 0.0, 0.0), DT, (Q_VV, Q_TT, Q_TT, (0.003 * DT) ** 2))
        true_v += 1.0 * DT
        if k % round(0.125 / DT) == 0:
            h.fuse(VN, true_v, R_VEL)
            assert abs(h.x[BX]) <= 0.4 and abs(h.x[BY]) <= 0.4
    assert h.x[BX] < -0.1  # a_est = f - b: a negative bias reads as acceleration north
    assert h.x[RE] < -0.001  # and a tilt toward north (theta_E x f_D)
    assert abs(h.x[VN] - true_v) < 0.5
