"""The position estimate PX4 flies on in SITL with SIH: EKF2 fusing SIH's noisy IMU and
the simulated GPS (pure, seeded, deterministic for a given seed).

PX4's controllers never see SIH's true state. ``vehicle_local_position`` (what
mc_pos_control closes its loops on and what LOCAL_POSITION_NED reports) is EKF2's
estimate, built from:

- SIH's IMU, white noise per 250 Hz sample when armed (``simulator_sih/sih.cpp``,
  ``reconstruct_sensors_signals``): accelerometer 0.5 / 1.7 / 1.4 m/s^2 and gyro
  0.14 / 0.07 / 0.03 rad/s on body x / y / z;
- ``sensor_gps_sim`` (``SensorGpsSim.cpp``): 8 Hz, position with white noise 0.2 m
  horizontal and 0.5 m vertical, velocity with 0.06 / 0.077 / 0.158 m/s, reported
  accuracies ``eph`` 0.9 m, ``epv`` 1.78 m, ``s_variance_m_s`` 0.4 m/s, no delay
  (airframe 10040 sets ``EKF2_GPS_DELAY`` 0);
- EKF2 (``EKF/aid_sources/gnss/gps_control.cpp``, ``covariance.cpp``): measurement noise
  ``max(eph, EKF2_GPS_P_NOISE)`` horizontally, ``max(epv, 1.5 EKF2_GPS_P_NOISE)`` in
  height (``EKF2_HGT_REF`` 1, GPS), ``max(s_variance, EKF2_GPS_V_NOISE)`` on velocity,
  and process noise from ``EKF2_ACC_NOISE`` 0.35 m/s^2 and ``EKF2_GYR_NOISE`` 0.015 rad/s
  per ``EKF2_PREDICT_US`` step.

The filter assumes an accelerometer five times and a gyro ten times quieter than SIH's,
and GPS positions four times noisier than they are, so it leans on the integrated IMU:
the attitude estimate drifts by about a degree, which EKF2 sees only through the GPS
velocity innovations, and turns gravity into a slowly varying false acceleration; the
velocity estimate carries a bias of a few tenths of a m/s for seconds at a time. The
controller closes on that estimate, so the vehicle "wanders" around a held point, and
after a manoeuvre it can stand still 0.5 m short while believing it moves at 0.2 m/s
(seen on PX4 at the end of the 3 m/s line: flown time 20.1 s against 17.6 s). Measured on PX4 v1.16 SITL (ulog, vehicle_local_position against
vehicle_local_position_groundtruth, hover and survey speeds): estimate error 0.19-0.27 m
RMS horizontally, velocity error 0.14-0.19 m/s RMS, no lag (best alignment at 0 ms).

Modelled here as EKF2's position / velocity / attitude-error / accelerometer-bias
filter in one (``ins_filter``): predicted with the noisy specific force turned by the
attitude error (``theta x f``) and the gyro noise integrated into that error, fused
with the noisy GPS at 8 Hz with EKF2's variances; the attitude loop then leaves the
true thrust turned by minus the attitude error (``Multicopter._control``). The
horizontal accelerometer bias (body x, y) is a state as in EKF2 (``EKF2_ABIAS_INIT``,
``EKF2_ACC_B_NOISE``, held within ``EKF2_ABL_LIM``); the vertical bias, the gyro bias
and the magnetometer states are left out.

The heading, measured on PX4 v1.16 SITL (ulogs of the twin manoeuvres and the demo
survey, ``vehicle_attitude`` against ``vehicle_attitude_groundtruth``,
``estimator_states.covariances[2]``): EKF2 aligns its heading in flight from the
magnetometer (``resetMagHeading``, variance ``EKF2_HEAD_NOISE``^2) and its 3-axis
magnetometer fusion brings its sigma to 10-11 deg, no lower, as the magnetometer bias
states take up the rest; the true error then is 1-2 deg. Hovering at a fixed heading
nothing observes it; every acceleration does, through the GNSS velocity innovations, and
moves it by whatever velocity error tilt and accelerometer noise left: over the twin
flight 4.3-7.7 deg RMS, up to 8.6-15.6 deg, 1.3-1.8 deg/s RMS, EKF2's sigma ending at
0.7 deg. The model, from EKF2's equations with those starting figures (seeds 1234, 1-6,
the twin flight chained): 2.3-6.6 deg RMS, up to 5.6-15.4 deg, 1.0-1.8 deg/s, sigma
0.6 deg. Each such error integrates the next accelerations partly across the track (0.5 m/s
of false cross velocity after a 3 m/s ramp at 10 deg) until GNSS velocity catches it:
PX4's cross-track wander on the lines and the corner.

What that still leaves out, measured the same way:

- after the take-off, in the hover before the first manoeuvre, EKF2's heading error
  grows from 1-2 deg to 7-12 deg within 6 s (15 ulogs: 8.1 deg RMS when the first
  manoeuvre starts, positive in 12, EKF2's sigma falling from 9.7 to 5.5 deg): the
  estimate is corrected away from the true heading by about 1.4 deg/s while SIH's gyro
  and magnetometer are unbiased, and the vehicle, holding the estimated heading, turns
  the other way. Not identified (EKF2's gyro z bias moves by only 0.1-0.4 deg/s); here
  the first manoeuvre starts at the aligned 1.5 deg, so the first line's cross-track
  wander varies more from seed to seed than PX4's (smooth line RMS 0.59-0.95 m over
  seeds, PX4 0.83-0.93 m over runs);

- the roll error averages 1.8 deg (RMS 2.2, pitch 0.6) with a false accelerometer bias
  of 0.3-0.4 m/s^2 on body y (at ``EKF2_ABL_LIM``): the tilt limit binds on the
  estimated attitude, so rolling one way PX4 gets 3-4 deg less true tilt than 45 deg
  (the corner's second leg: PX4 trails 0.7-1.1 m more than this model). The bias
  states end the chained twin flight at 0.02-0.23 m/s^2 (seeds 1234, 1-6) with the
  tilt error at most 1.3 deg: SIH's gyro noise (0.14 rad/s on body x, twice body y's)
  walks the true roll, the GNSS sees only tilt and bias together, and EKF2 splits the
  drift into more bias than this filter does;
- in a sustained climb at 3 m/s EKF2's vertical velocity reads 0.065 m/s faster than
  both the truth and its own height's derivative (GNSS velocity innovation -0.07 m/s
  throughout): with the velocity setpoint at ``MPC_Z_VEL_MAX_UP`` the position error
  this leaves is never made up, and PX4 ends the demo survey's climb 0.9 m low, where
  this filter ends it within 0.2 m;
- on the 10 m/s dash, at the tilt limit, the truth sinks 0.15-0.20 m/s while EKF2's
  height moves 0.03-0.05 m/s (its vertical velocity does read the sink): the vertical
  loop, holding the estimated height, lets the collective thrust fall to 0.677-0.686
  (0.694 holds altitude at 45 deg), and the horizontal thrust at the limit with it:
  PX4's dash ends at 9.4-9.6 m/s true speed where SIH's drag alone allows 9.8, which is
  most of its run-to-run spread (dash RMS 3.55-5.30 m; this model 3.68 m).
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping
from dataclasses import dataclass, field

from onboard.rotation import Quat, rotate
from onboard.sim.ins_filter import (
    ATTITUDE,
    BX,
    BY,
    PD,
    PE,
    PN,
    POSITION,
    RD,
    VD,
    VE,
    VELOCITY,
    VN,
    Array,
    InsFilter,
)

Vec3 = tuple[float, float, float]

ESTIMATOR_DEFAULTS: dict[str, float] = {
    "EKF2_GPS_P_NOISE": 0.5,
    "EKF2_GPS_V_NOISE": 0.3,
    "EKF2_ACC_NOISE": 0.35,
    "EKF2_GYR_NOISE": 0.015,
    "EKF2_PREDICT_US": 10000.0,
    "EKF2_ACC_B_NOISE": 0.003,
    "EKF2_ABIAS_INIT": 0.2,
    "EKF2_ABL_LIM": 0.4,
}

# sensor_gps_sim and SIH constants (not parameters in PX4 v1.16).
GPS_INTERVAL_S = 0.125
GPS_POS_NOISE_M: Vec3 = (0.2, 0.2, 0.5)
GPS_VEL_NOISE_M_S: Vec3 = (0.06, 0.077, 0.158)
GPS_EPH_M = 0.9
GPS_EPV_M = 1.78
GPS_SACC_M_S = 0.4
SIH_ACCEL_NOISE_ARMED: Vec3 = (0.5, 1.7, 1.4)  # body x, y, z, m/s^2 per sample
SIH_GYRO_NOISE_ARMED: Vec3 = (0.14, 0.07, 0.03)  # body x, y, z, rad/s per sample
SIH_SEED = 1234  # sih.cpp seeds its generator with srand(1234)
# EKF2's heading right after its in-flight magnetometer alignment, measured on PX4 v1.16
# SITL (15 ulogs, vehicle_attitude against vehicle_attitude_groundtruth and
# estimator_states.covariances[2], 2-5 s after cs_mag_aligned_in_flight): the true error
# 1.3-2.0 deg RMS, the filter's own sigma 9.3-11.7 deg, held while hovering.
YAW_ERROR_ALIGNED_RAD = math.radians(1.5)
YAW_SIGMA_ALIGNED_RAD = math.radians(10.5)


@dataclass
class GnssInsEstimator:
    """EKF2's local position estimate on SIH's sensors; ``step`` once per physics step."""

    params: Mapping[str, float] = field(default_factory=dict)
    seed: int = SIH_SEED
    _f: InsFilter | None = None
    _rng: random.Random = field(init=False)
    _since_gps: float = 0.0
    _aligned: bool = False
    _alignments: int = 0  # the alignment draws its own generator: SIH's noise stream stays
    _cov0: Array = field(init=False)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)
        self._cov0 = self._converged_covariance()

    def _converged_covariance(self) -> Array:
        """The filter's covariance after settling on the ground (PX4 arms only once EKF2
        has converged): the prediction/fusion recursion run without data for 60 s."""
        dt = 0.01
        ins = InsFilter.at_rest(0.25)
        q_vv, q_tt = self._process_noise(dt)
        r_pos, r_vel = self._gps_variances()
        for k in range(round(60.0 / dt)):
            ins.predict((0.0, 0.0, 0.0), dt, (q_vv, q_tt, q_tt, 0.0))
            if k % round(GPS_INTERVAL_S / dt) == 0:
                for i in range(3):
                    ins.fuse(POSITION[i], float(ins.x[POSITION[i]]), r_pos[i])
                    ins.fuse(VELOCITY[i], float(ins.x[VELOCITY[i]]), r_vel)
        return ins.cov

    def _process_noise(self, dt: float) -> tuple[float, float]:
        """EKF2's process noise per ``dt``: ``EKF2_ACC_NOISE`` and ``EKF2_GYR_NOISE``
        per EKF2_PREDICT_US step, scaled to the step length."""
        steps = dt / (self._p("EKF2_PREDICT_US") * 1e-6)
        period = self._p("EKF2_PREDICT_US") * 1e-6
        q_vv = (self._p("EKF2_ACC_NOISE") * period) ** 2 * steps
        q_tt = (self._p("EKF2_GYR_NOISE") * period) ** 2 * steps
        return q_vv, q_tt

    def _gps_variances(self) -> tuple[tuple[float, float, float], float]:
        p_noise = self._p("EKF2_GPS_P_NOISE")
        r_h = max(GPS_EPH_M, p_noise) ** 2
        r_pos = (r_h, r_h, max(GPS_EPV_M, 1.5 * p_noise) ** 2)
        return r_pos, max(GPS_SACC_M_S, self._p("EKF2_GPS_V_NOISE"), 0.01) ** 2

    def _p(self, name: str) -> float:
        return float(self.params.get(name, ESTIMATOR_DEFAULTS[name]))

    def reset(self, position: Vec3, velocity: Vec3) -> None:
        """Start converged on the truth (PX4 arms only once EKF2 has settled); the
        heading is aligned again at the first step in the air."""
        ins = InsFilter(self._cov0.copy(), self._p("EKF2_ABL_LIM"))
        ins.x[list(POSITION + VELOCITY)] = (*position, *velocity)
        ins.set_accel_bias_variance(self._p("EKF2_ABIAS_INIT") ** 2)
        self._f = ins
        self._since_gps = 0.0
        self._aligned = False

    @property
    def ready(self) -> bool:
        return self._f is not None

    @property
    def position(self) -> Vec3:
        x = self._ins().x
        return (float(x[PN]), float(x[PE]), float(x[PD]))

    @property
    def velocity(self) -> Vec3:
        x = self._ins().x
        return (float(x[VN]), float(x[VE]), float(x[VD]))

    @property
    def attitude_error(self) -> Vec3:
        """Estimated minus true attitude, a rotation vector in NED (rad)."""
        return self._ins().attitude_error

    @property
    def yaw_error(self) -> float:
        """Estimated minus true heading (rad)."""
        return self._ins().attitude_error[2]

    @property
    def yaw_sigma(self) -> float:
        """The filter's own heading standard deviation (rad), EKF2's ``covariances[2]``."""
        return math.sqrt(max(0.0, float(self._ins().cov[RD, RD])))

    @property
    def accel_bias(self) -> tuple[float, float]:
        """EKF2's horizontal accelerometer bias estimate, body x and y (m/s^2)."""
        x = self._ins().x
        return (float(x[BX]), float(x[BY]))

    def true_thrust(self, commanded: Vec3) -> Vec3:
        """The thrust vector (NED) that the attitude loop, closing on the estimated
        attitude, really sets for ``commanded``."""
        return self._ins().true_thrust(commanded)

    def align_heading(self, error_rad: float, sigma_rad: float) -> None:
        """Set the heading error and the filter's heading sigma (EKF2's yaw reset); the
        first step in the air does this with the in-flight alignment's figures."""
        self._ins().set_heading(error_rad, sigma_rad**2)
        self._aligned = True

    def _ins(self) -> InsFilter:
        if self._f is None:
            raise RuntimeError("GnssInsEstimator: reset() before reading the estimate")
        return self._f

    def step(self, position: Vec3, velocity: Vec3, accel: Vec3, q: Quat, dt: float) -> None:
        """Predict with SIH's noisy accelerometer and gyro, fuse a GPS sample every 125 ms."""
        if self._f is None:
            self.reset(position, velocity)
        ins = self._ins()
        gauss = self._rng.gauss
        if not self._aligned:
            # EKF2's in-flight magnetometer alignment, then 3-axis fusion: a small true
            # error, a large variance that only accelerations bring down.
            error = random.Random(self.seed + self._alignments).gauss(0.0, YAW_ERROR_ALIGNED_RAD)
            self._alignments += 1
            self.align_heading(error, YAW_SIGMA_ALIGNED_RAD)
        ax, ay, az = SIH_ACCEL_NOISE_ARMED
        acc_noise = rotate(q, (gauss(0.0, ax), gauss(0.0, ay), gauss(0.0, az)))
        # Gyro noise integrates into the attitude error (body rates turned into NED).
        gx, gy, gz = SIH_GYRO_NOISE_ARMED
        w = rotate(q, (gauss(0.0, gx) * dt, gauss(0.0, gy) * dt, gauss(0.0, gz) * dt))
        for i in range(3):
            ins.x[ATTITUDE[i]] += w[i]
        bx = rotate(q, (1.0, 0.0, 0.0))
        yaw = math.atan2(bx[1], bx[0])
        q_vv, q_tt = self._process_noise(dt)
        q_bias = (self._p("EKF2_ACC_B_NOISE") * dt) ** 2
        measured = (accel[0] + acc_noise[0], accel[1] + acc_noise[1], accel[2] + acc_noise[2])
        ins.predict(measured, dt, (q_vv, q_tt, q_tt, q_bias), yaw)
        self._since_gps += dt
        if self._since_gps + 1e-9 < GPS_INTERVAL_S:
            return
        self._since_gps -= GPS_INTERVAL_S
        r_pos, r_vel = self._gps_variances()
        for i in range(3):
            ins.fuse(POSITION[i], position[i] + gauss(0.0, GPS_POS_NOISE_M[i]), r_pos[i])
            ins.fuse(VELOCITY[i], velocity[i] + gauss(0.0, GPS_VEL_NOISE_M_S[i]), r_vel)
