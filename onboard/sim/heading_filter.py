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

import numpy as np
import numpy.typing as npt

from onboard.constants import GRAVITY as G

Array = npt.NDArray[np.float64]

PN, PE, VN, VE, TN, TE, PSI = range(7)
POSITION = (PN, PE)
VELOCITY = (VN, VE)


class HorizontalFilter:
    """The 7 horizontal states and their covariance; ``predict`` per IMU step, ``fuse``
    per GNSS sample and component."""

    def __init__(self, cov: Array) -> None:
        self.x: Array = np.zeros(7)
        self.cov: Array = np.array(cov, dtype=float)

    @classmethod
    def at_rest(cls, p0: float) -> HorizontalFilter:
        """Position and velocity variance ``p0``, tilt 1e-4 rad^2, heading known."""
        return cls(np.diag([p0, p0, p0, p0, 1e-4, 1e-4, 0.0]))

    @property
    def psi(self) -> float:
        return float(self.x[PSI])

    def predict(
        self, acc: tuple[float, float], dt: float, q_vv: float, q_tt: float, q_yaw: float
    ) -> None:
        """Integrate the measured horizontal specific force ``acc`` (NED) as EKF2 does in
        its own, slightly wrong, attitude: plus ``G tilt`` and ``psi x acc``; the
        covariance couples velocity and heading through the same measured force."""
        x = self.x
        f_n, f_e = acc
        a_n = f_n + G * x[TN] - x[PSI] * f_e
        a_e = f_e + G * x[TE] + x[PSI] * f_n
        x[PN] += x[VN] * dt + 0.5 * a_n * dt * dt
        x[PE] += x[VE] * dt + 0.5 * a_e * dt * dt
        x[VN] += a_n * dt
        x[VE] += a_e * dt
        f = np.eye(7)
        f[PN, VN] = f[PE, VE] = dt
        f[VN, TN] = f[VE, TE] = G * dt
        f[VN, PSI] = -f_e * dt
        f[VE, PSI] = f_n * dt
        self.cov = f @ self.cov @ f.T
        self.cov[VN, VN] += q_vv
        self.cov[VE, VE] += q_vv
        self.cov[TN, TN] += q_tt
        self.cov[TE, TE] += q_tt
        self.cov[PSI, PSI] += q_yaw

    def fuse(self, index: int, z: float, r: float) -> None:
        """Scalar Kalman update of state ``index`` (a position or a velocity)."""
        c = self.cov
        s = c[index, index] + r
        k = c[:, index] / s
        self.x += k * (z - self.x[index])
        self.cov = c - np.outer(k, c[index, :])

    def set_heading(self, psi: float, variance: float) -> None:
        """EKF2's in-flight heading reset: the error and its variance, uncorrelated with
        the other states (``resetQuatStateYaw``)."""
        self.x[PSI] = psi
        self.cov[PSI, :] = 0.0
        self.cov[:, PSI] = 0.0
        self.cov[PSI, PSI] = variance
