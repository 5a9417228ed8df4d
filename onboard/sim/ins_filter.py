"""EKF2's navigation states as one coupled filter: position, velocity, the attitude error
(a rotation vector, NED: roll/pitch-like tilt about north and east, heading about down)
and the horizontal accelerometer bias (pure, numpy).

Why coupled: EKF2 rotates the measured specific force ``f`` into NED with its own,
slightly wrong, attitude, so its velocity prediction carries ``theta x f``
(``EKF/covariance.cpp``, the velocity rows of its Jacobian):

- hovering, ``f`` is gravity's reaction and a tilt error reads as a horizontal
  acceleration, which the GNSS velocity sees, but indistinguishable from an
  accelerometer bias: the two drift together along the direction GNSS cannot see;
- accelerating, ``f`` has a horizontal part: the heading error turns it across the
  track (0.5 m/s of false cross velocity after a 3 m/s ramp at 10 deg), a tilt error
  turns it into a false vertical acceleration, and both become observable through the
  GNSS velocity innovations, and only then. The next fusion moves them by whatever
  velocity error it finds, including the errors that accelerometer noise left there.

``p``/``v`` are the estimate itself; the attitude error and the bias are the estimate's
errors against the truth (the simulator knows both, SIH's IMU has no bias), which the
filter's own model only sees through the GNSS innovations, as EKF2 does.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from onboard.constants import GRAVITY as G

Array = npt.NDArray[np.float64]
Vec3 = tuple[float, float, float]

PN, PE, PD, VN, VE, VD, RN, RE, RD, BX, BY = range(11)
N_STATES = 11
POSITION = (PN, PE, PD)
VELOCITY = (VN, VE, VD)
ATTITUDE = (RN, RE, RD)
ACCEL_BIAS = (BX, BY)


def cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


class InsFilter:
    """The states and their covariance; ``predict`` per IMU step, ``fuse`` per GNSS
    sample and component."""

    def __init__(self, cov: Array, bias_limit: float = 0.4) -> None:
        self.x: Array = np.zeros(N_STATES)
        self.cov: Array = np.array(cov, dtype=float)
        self.bias_limit = bias_limit

    @classmethod
    def at_rest(cls, p0: float, bias_limit: float = 0.4) -> InsFilter:
        """Position and velocity variance ``p0``, tilt 1e-4 rad^2, heading and
        accelerometer bias known."""
        diag = [p0] * 6 + [1e-4, 1e-4, 0.0, 0.0, 0.0]
        return cls(np.diag(diag), bias_limit)

    @property
    def attitude_error(self) -> Vec3:
        x = self.x
        return (float(x[RN]), float(x[RE]), float(x[RD]))

    def predict(
        self, acc: Vec3, dt: float, noise: tuple[float, float, float, float], yaw: float = 0.0
    ) -> None:
        """Integrate the measured acceleration ``acc`` (NED, gravity removed) as EKF2
        does in its own attitude: plus ``theta x f`` with ``f`` the specific force, less
        the estimated bias turned from body axes by ``yaw``. ``noise``: process
        variances per step of velocity, tilt, heading and bias."""
        x = self.x
        f_n, f_e, f_d = acc[0], acc[1], acc[2] - G
        d = cross(self.attitude_error, (f_n, f_e, f_d))
        c, s = math.cos(yaw), math.sin(yaw)
        b_n, b_e = c * x[BX] - s * x[BY], s * x[BX] + c * x[BY]
        a = (acc[0] + d[0] - b_n, acc[1] + d[1] - b_e, acc[2] + d[2])
        for i in range(3):
            x[PN + i] += x[VN + i] * dt + 0.5 * a[i] * dt * dt
            x[VN + i] += a[i] * dt
        f = np.eye(N_STATES)
        for i in range(3):
            f[PN + i, VN + i] = dt
        # d(theta x f)/d theta = -[f x]
        f[VN, RE], f[VN, RD] = f_d * dt, -f_e * dt
        f[VE, RN], f[VE, RD] = -f_d * dt, f_n * dt
        f[VD, RN], f[VD, RE] = f_e * dt, -f_n * dt
        f[VN, BX], f[VN, BY], f[VE, BX], f[VE, BY] = -c * dt, s * dt, -s * dt, -c * dt
        self.cov = f @ self.cov @ f.T
        q_vv, q_tt, q_yaw, q_bias = noise
        for i, q in ((VN, q_vv), (VE, q_vv), (VD, q_vv), (RN, q_tt), (RE, q_tt), (RD, q_yaw)):
            self.cov[i, i] += q
        self.cov[BX, BX] += q_bias
        self.cov[BY, BY] += q_bias

    def fuse(self, index: int, z: float, r: float) -> None:
        """Scalar Kalman update of state ``index`` (a position or a velocity)."""
        c = self.cov
        k = c[:, index] / (c[index, index] + r)
        self.x += k * (z - self.x[index])
        self.cov = c - np.outer(k, c[index, :])
        lim = self.bias_limit
        self.x[BX] = min(max(self.x[BX], -lim), lim)  # EKF2_ABL_LIM
        self.x[BY] = min(max(self.x[BY], -lim), lim)

    def _set_uncorrelated(self, index: int, value: float, variance: float) -> None:
        self.x[index] = value
        self.cov[index, :] = 0.0
        self.cov[:, index] = 0.0
        self.cov[index, index] = variance

    def set_heading(self, psi: float, variance: float) -> None:
        """EKF2's in-flight heading reset: the error and its variance, uncorrelated with
        the other states (``resetQuatStateYaw``)."""
        self._set_uncorrelated(RD, psi, variance)

    def set_accel_bias_variance(self, variance: float) -> None:
        """Uncorrelated bias variance: EKF2 does not learn the horizontal bias on the
        ground (``updateIMUBiasInhibit``), so it takes off with ``EKF2_ABIAS_INIT``^2."""
        for i in ACCEL_BIAS:
            self._set_uncorrelated(i, float(self.x[i]), variance)

    def true_thrust(self, commanded: Vec3) -> Vec3:
        """The attitude loop closes on the estimated attitude: the thrust it sets is the
        commanded one turned by minus the attitude error."""
        d = cross(self.attitude_error, commanded)
        return (commanded[0] - d[0], commanded[1] - d[1], commanded[2] - d[2])
