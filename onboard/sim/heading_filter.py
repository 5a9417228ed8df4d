"""EKF2's horizontal states as one coupled filter: north / east position and velocity, the
tilt error on both axes and the heading (yaw) error (pure, numpy).

Why coupled: a heading error ``psi`` rotates the measured specific force ``f`` into the
wrong direction, so the velocity prediction picks up ``psi x f`` = (-psi f_E, psi f_N),
i.e. every along-track acceleration is integrated partly across the track. The same
term makes the heading observable through the GNSS velocity innovations while the
vehicle accelerates, and only then: EKF2 (``EKF/covariance.cpp``, the velocity rows of
its Jacobian) builds the velocity/heading covariance from the specific force, and the
next GNSS velocity fusion moves the heading by whatever velocity error it finds,
including the errors that tilt and accelerometer noise left there. Hovering at a fixed
heading nothing moves it (its 3-axis magnetometer fusion cannot tell a heading error
from its own magnetometer bias states at constant yaw).

``p``/``v`` are the estimate itself; ``tilt`` and ``psi`` are the estimate's errors
against the true attitude (the simulator knows both), which the filter's own model only
sees through the GNSS innovations, as EKF2 does.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from onboard.constants import GRAVITY as G

Array = npt.NDArray[np.float64]

PN, PE, VN, VE, TN, TE, PSI, BX, BY = range(9)
N_STATES = 9
POSITION = (PN, PE)
VELOCITY = (VN, VE)
ACCEL_BIAS = (BX, BY)


class HorizontalFilter:
    """The horizontal states and their covariance; ``predict`` per IMU step, ``fuse``
    per GNSS sample and component. The accelerometer bias (body x, y) is EKF2's
    estimate of a bias SIH's IMU does not have: its value is its error."""

    def __init__(self, cov: Array, bias_limit: float = 0.4) -> None:
        self.x: Array = np.zeros(N_STATES)
        self.cov: Array = np.array(cov, dtype=float)
        self.bias_limit = bias_limit

    @classmethod
    def at_rest(cls, p0: float, bias_limit: float = 0.4) -> HorizontalFilter:
        """Position and velocity variance ``p0``, tilt 1e-4 rad^2, heading and
        accelerometer bias known."""
        return cls(np.diag([p0, p0, p0, p0, 1e-4, 1e-4, 0.0, 0.0, 0.0]), bias_limit)

    @property
    def psi(self) -> float:
        return float(self.x[PSI])

    def predict(
        self,
        acc: tuple[float, float],
        dt: float,
        noise: tuple[float, float, float, float],
        yaw: float = 0.0,
    ) -> None:
        """Integrate the measured horizontal specific force ``acc`` (NED) as EKF2 does in
        its own, slightly wrong, attitude: plus ``G tilt`` and ``psi x acc``, less the
        estimated bias turned from body axes by ``yaw``; the covariance couples velocity
        with heading and bias through the same force. ``noise``: process variances per
        step of velocity, tilt, heading and bias."""
        x = self.x
        f_n, f_e = acc
        c, s = math.cos(yaw), math.sin(yaw)
        b_n, b_e = c * x[BX] - s * x[BY], s * x[BX] + c * x[BY]
        a_n = f_n + G * x[TN] - x[PSI] * f_e - b_n
        a_e = f_e + G * x[TE] + x[PSI] * f_n - b_e
        x[PN] += x[VN] * dt + 0.5 * a_n * dt * dt
        x[PE] += x[VE] * dt + 0.5 * a_e * dt * dt
        x[VN] += a_n * dt
        x[VE] += a_e * dt
        f = np.eye(N_STATES)
        f[PN, VN] = f[PE, VE] = dt
        f[VN, TN] = f[VE, TE] = G * dt
        f[VN, PSI] = -f_e * dt
        f[VE, PSI] = f_n * dt
        f[VN, BX], f[VN, BY], f[VE, BX], f[VE, BY] = -c * dt, s * dt, -s * dt, -c * dt
        self.cov = f @ self.cov @ f.T
        q_vv, q_tt, q_yaw, q_bias = noise
        for i, q in ((VN, q_vv), (VE, q_vv), (TN, q_tt), (TE, q_tt), (PSI, q_yaw)):
            self.cov[i, i] += q
        self.cov[BX, BX] += q_bias
        self.cov[BY, BY] += q_bias

    def fuse(self, index: int, z: float, r: float) -> None:
        """Scalar Kalman update of state ``index`` (a position or a velocity)."""
        c = self.cov
        s = c[index, index] + r
        k = c[:, index] / s
        self.x += k * (z - self.x[index])
        self.cov = c - np.outer(k, c[index, :])
        lim = self.bias_limit
        self.x[BX] = min(max(self.x[BX], -lim), lim)  # EKF2_ABL_LIM
        self.x[BY] = min(max(self.x[BY], -lim), lim)

    def set_heading(self, psi: float, variance: float) -> None:
        """EKF2's in-flight heading reset: the error and its variance, uncorrelated with
        the other states (``resetQuatStateYaw``)."""
        self.x[PSI] = psi
        self.cov[PSI, :] = 0.0
        self.cov[:, PSI] = 0.0
        self.cov[PSI, PSI] = variance

    def set_accel_bias_variance(self, variance: float) -> None:
        """Uncorrelated bias variance: EKF2 does not learn the horizontal bias on the
        ground (``updateIMUBiasInhibit``), so it takes off with ``EKF2_ABIAS_INIT``^2."""
        for i in ACCEL_BIAS:
            self.cov[i, :] = 0.0
            self.cov[:, i] = 0.0
            self.cov[i, i] = variance
