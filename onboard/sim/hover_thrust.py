"""PX4 v1.16's hover-thrust estimator (``mc_hover_thrust_estimator``), as the position
controller sees it (``MPC_USE_HTE`` 1, the default).

PX4 does not know the hover thrust: it starts from ``MPC_THR_HOVER`` and learns it in
flight from the vertical acceleration against the vertical thrust, a one-state Kalman filter
(``ZeroOrderHoverThrustEkf``) that assumes the vertical thrust is all that accelerates the
vehicle. SIH's linear drag (``SIH_KDV``) breaks that assumption whenever the vehicle climbs or
sinks: in a steady 3 m/s climb it needs 30 % more thrust for no acceleration, and the
estimate creeps up, to fall back over the seconds after. Measured on PX4 v1.16 SITL (demo
survey, flown by the daemon): 0.563-0.570 after the climb to the survey altitude, down to
0.50 within 15 s of level flight (the true hover thrust is 0.49). While it is wrong, PX4
turns every commanded acceleration into the wrong thrust, horizontally too, and the vehicle
trails its setpoint: this is why.

The filter is PX4's, step for step (``zero_order_hover_thrust_ekf.cpp``): predict adds
``HTE_HT_NOISE^2 dt^2``; the innovation is gated at ``HTE_ACC_GATE`` sigma and a persistent
offset bumps the variance; the measurement noise is learnt (2 s) and scaled up above
``HTE_VZ_THR`` / ``HTE_VXY_THR``; the estimate is bounded to ``MPC_THR_HOVER`` +-
``HTE_THR_RANGE``. The controller takes it once it has been valid (variance < 0.001 and, the
first time, a passing test ratio) for 2 s, and re-bases its vertical integrator so that the
thrust does not jump (``PositionControl::updateHoverThrust``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from onboard.constants import GRAVITY as G

# zero_order_hover_thrust_ekf.hpp's constants
_NOISE_LEARNING_TIME_CONSTANT_S = 2.0
_LPF_TIME_CONSTANT_S = 1.0
_ACC_VAR_INIT = 5.0
_ACC_VAR_MIN, _ACC_VAR_MAX = 1.0, 400.0
_STATE_VAR_MIN, _STATE_VAR_MAX = 1e-10, 1.0
_LARGE_OFFSET_RATIO = 0.2
_VALID_VAR = 0.001
_VALID_HYSTERESIS_S = 2.0  # MulticopterHoverThrustEstimator: false -> true after 2 s
# The estimator runs on every vehicle_local_position (EKF2's output, 125 Hz in SITL's log);
# its process noise grows with dt^2 per update, so the update rate is part of the model.
UPDATE_RATE_HZ = 125.0

# name -> PX4 v1.16 default (hover_thrust_estimator_params.c; MPC_USE_HTE mc_pos_control)
HTE_PARAMETERS: dict[str, float] = {
    "MPC_USE_HTE": 1.0,
    "HTE_HT_NOISE": 0.0036,
    "HTE_ACC_GATE": 3.0,
    "HTE_HT_ERR_INIT": 0.1,
    "HTE_VXY_THR": 10.0,
    "HTE_VZ_THR": 2.0,
    "HTE_THR_RANGE": 0.2,
}


@dataclass
class HoverThrustEkf:
    """``ZeroOrderHoverThrustEkf``: the hover thrust and its variance."""

    hover_thrust: float
    state_var: float
    process_var: float
    gate_size: float
    hover_min: float
    hover_max: float
    acc_var: float = _ACC_VAR_INIT
    acc_var_scale: float = 1.0
    dt: float = 0.02
    residual_lpf: float = 0.0
    signed_ratio_lpf: float = 0.0
    innov_test_ratio: float = 0.0

    def predict(self, dt: float) -> None:
        self.state_var += self.process_var * dt * dt
        self.dt = dt

    def fuse_acc_z(self, acc_z_up: float, thrust_up: float) -> None:
        """One measurement: vertical acceleration and vertical thrust, both positive up."""
        h = -G * thrust_up / (self.hover_thrust * self.hover_thrust)
        r = self.acc_var * self.acc_var_scale
        innov_var = max(h * self.state_var * h + r, r)
        innov = acc_z_up - (G * thrust_up / self.hover_thrust - G)
        gain = self.state_var * h / innov_var
        ratio = innov * innov / (self.gate_size * self.gate_size * innov_var)
        residual = innov
        if ratio < 1.0:
            self.hover_thrust = min(
                max(self.hover_thrust + gain * innov, self.hover_min), self.hover_max
            )
            self.state_var = min(
                max((1.0 - gain * h) * self.state_var, _STATE_VAR_MIN), _STATE_VAR_MAX
            )
            residual = acc_z_up - (G * thrust_up / self.hover_thrust - G)
        elif abs(self.signed_ratio_lpf) > _LARGE_OFFSET_RATIO:
            # rejected for a while: the hover thrust jumped or the filter diverged
            self.state_var += 1e3 * self.process_var * self.dt * self.dt
        alpha = self.dt / (_LPF_TIME_CONSTANT_S + self.dt)
        self.residual_lpf = (1.0 - alpha) * self.residual_lpf + alpha * residual
        signed = math.copysign(min(ratio, 1.0), innov)
        self.signed_ratio_lpf = (1.0 - alpha) * self.signed_ratio_lpf + alpha * signed
        alpha_n = self.dt / (_NOISE_LEARNING_TIME_CONSTANT_S + self.dt)
        unbiased = residual - self.residual_lpf
        learnt = (1.0 - alpha_n) * self.acc_var + alpha_n * (
            unbiased * unbiased + h * self.state_var * h
        )
        self.acc_var = min(max(learnt, _ACC_VAR_MIN), _ACC_VAR_MAX)
        self.innov_test_ratio = ratio


@dataclass
class HoverThrustEstimator:
    """``MulticopterHoverThrustEstimator``: when the filter runs, and when its estimate is
    valid for the position controller."""

    params: Mapping[str, float]
    ekf: HoverThrustEkf = field(init=False)
    valid: bool = False
    _valid_since_s: float | None = None
    _since_update_s: float = 0.0
    _t_s: float = 0.0

    def __post_init__(self) -> None:
        self.ekf = self._fresh_ekf()

    def _p(self, name: str) -> float:
        return float(self.params.get(name, HTE_PARAMETERS.get(name, math.nan)))

    @property
    def configured(self) -> float:
        """``MPC_THR_HOVER``: what the controller flies on while not flying yet."""
        hover = self._p("MPC_THR_HOVER")
        return min(max(hover, 0.1), 0.9) if math.isfinite(hover) else 0.5

    def _fresh_ekf(self) -> HoverThrustEkf:
        hover = self.configured
        spread = self._p("HTE_THR_RANGE")
        return HoverThrustEkf(
            hover_thrust=hover,
            state_var=self._p("HTE_HT_ERR_INIT") ** 2,
            process_var=self._p("HTE_HT_NOISE") ** 2,
            gate_size=self._p("HTE_ACC_GATE"),
            hover_min=min(max(hover - spread, 0.0), 0.8),
            hover_max=min(max(hover + spread, 0.2), 0.9),
        )

    @property
    def in_use(self) -> bool:
        return self._p("MPC_USE_HTE") >= 0.5

    def reset(self) -> None:
        """Disarmed: back to ``MPC_THR_HOVER`` and its initial uncertainty."""
        self.ekf = self._fresh_ekf()
        self.valid = False
        self._valid_since_s = None
        self._since_update_s = 0.0

    def converged_at(self, hover_thrust: float) -> None:
        """As after a long hover at ``hover_thrust`` (a flight that starts in the air)."""
        self.reset()
        self.ekf.hover_thrust = hover_thrust
        self.ekf.state_var = _VALID_VAR / 10.0
        self.valid = True

    def step(
        self, dt: float, in_air: bool, acc_z_up: float, thrust_up: float, v_xy: float, v_z: float
    ) -> bool:
        """Advance ``dt`` of physics; True when an update published a valid estimate (the
        controller then takes :attr:`hover_thrust`)."""
        self._t_s += dt
        if not in_air:
            self.valid = False
            self._valid_since_s = None
            return False
        self._since_update_s += dt
        if self._since_update_s < 1.0 / UPDATE_RATE_HZ - 1e-9:
            return False
        step, self._since_update_s = self._since_update_s, 0.0
        ekf = self.ekf
        ekf.predict(step)
        coeff_z = max(abs(v_z) - self._p("HTE_VZ_THR") + 1.0, 1.0)
        coeff_xy = max(v_xy - self._p("HTE_VXY_THR") + 1.0, 1.0)
        ekf.acc_var_scale = max(coeff_xy, coeff_z) ** 2
        ekf.fuse_acc_z(acc_z_up, thrust_up)
        good = ekf.state_var < _VALID_VAR and (self.valid or ekf.innov_test_ratio < 1.0)
        if not good:
            self.valid, self._valid_since_s = False, None
        elif not self.valid:
            if self._valid_since_s is None:
                self._valid_since_s = self._t_s
            self.valid = self._t_s - self._valid_since_s >= _VALID_HYSTERESIS_S
        return self.valid

    @property
    def hover_thrust(self) -> float:
        return self.ekf.hover_thrust
