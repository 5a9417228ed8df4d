"""The simulated vehicle: PX4 v1.16's multicopter control cascade flying SIH's quadrotor
(pure, no I/O).

``Multicopter`` ties ``px4_control`` (position control), ``hover_thrust`` (PX4's estimate
of the hover thrust), ``att_rate_control`` (attitude, rate, allocation) and ``airframe`` (SIH
rigid body) together, reading PX4 parameters from
a live table so a PARAM_SET acts where it would on PX4. ``AutoGenerator`` stands in for
PX4's trajectory generators in the autonomous modes (HOLD, TAKEOFF, LAND, RTL).

Nothing here is fitted to a flight: the airframe constants are SIH_* parameters, the
controller is PX4's with MPC_* / MC_* parameters, both at PX4 v1.16's defaults.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from onboard.rotation import to_euler
from onboard.sim.airframe import Airframe, RigidBody, step_airframe
from onboard.sim.att_rate_control import RateControl, allocate, attitude_control
from onboard.sim.estimator import GnssInsEstimator
from onboard.sim.hover_thrust import HoverThrustEstimator
from onboard.sim.px4_control import PositionControl, attitude_setpoint
from onboard.sim.takeoff import TakeoffHandling, TakeoffState

Vec3 = tuple[float, float, float]

ZERO: Vec3 = (0.0, 0.0, 0.0)


def add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(a: Vec3, k: float) -> Vec3:
    return (a[0] * k, a[1] * k, a[2] * k)


@dataclass(frozen=True)
class Setpoint:
    """One controller setpoint; ``None`` in an axis means "not controlled at this level".

    Mirrors PX4's ``trajectory_setpoint`` as mavlink_receiver fills it from
    SET_POSITION_TARGET_LOCAL_NED (an ignored field is NaN there, ``None`` here).
    """

    position: tuple[float | None, float | None, float | None] = (None, None, None)
    velocity: tuple[float | None, float | None, float | None] = (None, None, None)
    acceleration: tuple[float | None, float | None, float | None] = (None, None, None)
    yaw: float | None = None


class Multicopter:
    """PX4's controllers and SIH's airframe, stepped together at the physics rate."""

    def __init__(
        self,
        params: Mapping[str, float],
        airframe: Airframe | None = None,
        estimator: GnssInsEstimator | None = None,
    ) -> None:
        self.params = params
        self.airframe = airframe if airframe is not None else Airframe.from_params(params)
        self.body = RigidBody()
        # PX4 starts from MPC_THR_HOVER and, with MPC_USE_HTE (the default), learns the
        # hover thrust in flight (onboard.sim.hover_thrust)
        self.hover_thrust_estimator = HoverThrustEstimator(params)
        self.position_control = PositionControl(params, self.hover_thrust_estimator.hover_thrust)
        self._in_air = False  # the estimator's: latched above 1 m, cleared on the ground
        self.takeoff = TakeoffHandling()
        self._collective = 0.0  # the last commanded collective thrust (0..1)
        self.rate_control = RateControl(params)
        # With an estimator the controllers and ``position``/``velocity`` are EKF2's
        # estimate, as in PX4 SITL; without, they are the true state (a perfect estimate).
        self.estimator = estimator

    # -- the state others read ------------------------------------------------------------

    @property
    def position(self) -> Vec3:
        """What PX4 reports and controls on: the estimate when one is modelled."""
        est = self._estimate_in_use()
        return est.position if est is not None else self.body.position

    @property
    def velocity(self) -> Vec3:
        est = self._estimate_in_use()
        return est.velocity if est is not None else self.body.velocity

    def _estimate_in_use(self) -> GnssInsEstimator | None:
        """The estimator when the controllers fly on its estimate (in the air, once ready)."""
        est = self.estimator
        return est if est is not None and est.ready and not self.body.on_ground else None

    @property
    def collective_thrust(self) -> float:
        """The last commanded collective thrust (0..1 of the rotors' maximum)."""
        return self._collective

    @property
    def acceleration(self) -> Vec3:
        return self.body.acceleration

    @property
    def attitude_rpy(self) -> Vec3:
        return to_euler(self.body.q)

    # -- stepping -------------------------------------------------------------------------

    def set_airframe(self, airframe: Airframe) -> None:
        """New SIH parameters in flight; the hover-thrust estimate follows at once (PX4's
        estimator takes a few seconds, which a PARAM_SET in a test does not care about)."""
        self.airframe = airframe
        self._hover_thrust_converged()

    def start_in_air(self) -> None:
        """As after a long hover: motors at the hover thrust, PX4's estimate converged."""
        self.body.on_ground = False
        self.body.motors = [self.airframe.hover_thrust] * 4
        self._in_air = True
        self.takeoff.skip_to_flight()
        self._hover_thrust_converged()

    def _hover_thrust_converged(self) -> None:
        """PX4's estimate, and the controller with it, at the airframe's true hover thrust."""
        hover = self.airframe.hover_thrust
        self.hover_thrust_estimator.converged_at(hover)
        self.position_control.hover_thrust = hover

    def reset_controllers(self) -> None:
        self.position_control.reset()
        self.rate_control.reset()

    def step(
        self,
        sp: Setpoint | None,
        yaw_sp: float,
        dt: float,
        armed: bool,
        wind: Vec3 = ZERO,
        *,
        landed: bool | None = None,
        want_takeoff: bool = False,
    ) -> None:
        """Advance ``dt``: disarmed motors stop; armed without a setpoint they idle at
        MPC_THR_MIN (PX4 spinning on the ground); otherwise the cascade flies ``sp``.

        ``landed`` (the land detector's) and ``want_takeoff`` drive PX4's smooth takeoff
        (:mod:`onboard.sim.takeoff`); ``landed`` None flies without it, as from the air.
        """
        self._update_takeoff(armed, landed, want_takeoff, dt)
        if not armed:
            u: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
            self._collective = 0.0
            self.reset_controllers()
        elif sp is None:
            idle = float(self.params.get("MPC_THR_MIN", 0.12))
            u = (idle, idle, idle, idle)
            self._collective = idle
            self.reset_controllers()
        else:
            u = self._control(*self._takeoff_limits(sp, dt), yaw_sp, dt)
        step_airframe(self.body, self.airframe, u, dt, wind if not self.body.on_ground else ZERO)
        self._estimate(armed, dt)
        self._estimate_hover_thrust(armed, u, dt)

    def _estimate_hover_thrust(self, armed: bool, u: tuple[float, ...], dt: float) -> None:
        """mc_hover_thrust_estimator on this step: vertical acceleration against the
        allocated thrust turned into the local frame, in the air only."""
        hte, b = self.hover_thrust_estimator, self.body
        if not armed or b.on_ground:
            # not flying: mc_pos_control flies on MPC_THR_HOVER (setHoverThrust)
            self.position_control.hover_thrust = hte.configured
        if not armed:
            hte.reset()
            self._in_air = False
            return
        if b.on_ground:
            self._in_air = False
        elif -b.position[2] > 1.0:
            self._in_air = True
        q = b.q
        cos_tilt = 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2])
        collective = sum(u) / len(u)
        v = self.velocity
        valid = hte.step(
            dt,
            self._in_air,
            -b.acceleration[2],
            collective * cos_tilt,
            math.hypot(v[0], v[1]),
            v[2],
        )
        if valid and hte.in_use:
            self.position_control.update_hover_thrust(hte.hover_thrust)

    def _estimate(self, armed: bool, dt: float) -> None:
        """EKF2 runs on the ground too, but the SIH noise that makes it wander is the
        armed-in-flight one; on the ground the estimate is held on the truth."""
        est, b = self.estimator, self.body
        if est is None:
            return
        if b.on_ground or not armed:
            est.reset(b.position, b.velocity)
        else:
            est.step(b.position, b.velocity, b.acceleration, b.q, dt)

    def _update_takeoff(
        self, armed: bool, landed: bool | None, want_takeoff: bool, dt: float
    ) -> None:
        tk = self.takeoff
        tk.spoolup_time_s = float(self.params.get("COM_SPOOLUP_TIME", 1.0))
        tk.ramp_time_s = float(self.params.get("MPC_TKO_RAMP_T", 3.0))
        tk.velocity_p_gain = float(self.params.get("MPC_Z_VEL_P_ACC", 4.0))
        if landed is None:
            if armed:
                tk.skip_to_flight()
            else:
                tk.update_state(False, True, False, dt)
            return
        # PX4's land detector says "landed" only at low thrust (maybe_landed: 10 % of the
        # range from MPC_THR_MIN to hover): the ramp's thrust clears it before lift-off
        thr_min = float(self.params.get("MPC_THR_MIN", 0.12))
        low_thrust = thr_min + (self.position_control.hover_thrust - thr_min) * 0.1
        tk.update_state(armed, landed and self._collective <= low_thrust, want_takeoff, dt)

    def _takeoff_limits(self, sp: Setpoint, dt: float) -> tuple[Setpoint, float, float | None]:
        """mc_pos_control around a takeoff: before the ramp no thrust at all (100 m/s^2
        down, integrators reset), in the ramp no vertical acceleration feed-forward; the
        upward velocity limit of the ramp and, until flying, no minimum thrust."""
        tk = self.takeoff
        max_up = float(self.params.get("MPC_Z_VEL_MAX_UP", 3.0))
        if tk.state < TakeoffState.RAMPUP:
            self.position_control.reset()
            sp = Setpoint(acceleration=(0.0, 0.0, 100.0), yaw=sp.yaw)
        elif tk.state == TakeoffState.RAMPUP and sp.velocity[2] is not None:
            sp = Setpoint(sp.position, sp.velocity, (sp.acceleration[0], sp.acceleration[1], None))
        limit_up = min(tk.update_ramp(dt, max_up), max_up)
        flying = tk.state >= TakeoffState.FLIGHT
        return sp, limit_up, None if flying else 0.0

    def _control(
        self, sp: Setpoint, vel_limit_up: float, thr_min: float | None, yaw_sp: float, dt: float
    ) -> tuple[float, ...]:
        b = self.body
        thr = self.position_control.update(
            sp.position,
            sp.velocity,
            sp.acceleration,
            self.position,
            self.velocity,
            dt,
            vel_limit_up=vel_limit_up,
            thr_min=thr_min,
        )
        est = self._estimate_in_use()
        if est is not None:
            # The attitude loop closes on the estimated attitude: the true thrust is the
            # commanded one turned by minus the estimate's attitude error.
            thr = est.true_thrust(thr)
        qd, collective = attitude_setpoint(thr, yaw_sp)
        self._collective = collective
        rate_sp = attitude_control(b.q, qd, self.params)
        torque = self.rate_control.update(b.rates, rate_sp, b.angular_accel, dt, b.on_ground)
        return allocate(collective, torque)


@dataclass
class AutoGenerator:
    """Kinematic setpoint generator for PX4's autonomous modes (HOLD, TAKEOFF, LAND, RTL).

    Moves a reference ``(r_s, v_s)`` towards a target with speed limits, an acceleration
    limit and a proportional approach (``approach_gain`` 1/s) near the target, which is
    how PX4's trajectory generators slow into a waypoint. The controller then tracks
    the reference with feed-forward, exactly as it tracks an offboard setpoint.
    """

    position: Vec3 = ZERO
    velocity: Vec3 = ZERO
    smoothing_per_s: float = 3.0

    def reset(self, position: Vec3, velocity: Vec3) -> None:
        self.position = position
        self.velocity = velocity

    def step(
        self,
        target: Vec3,
        max_xy: float,
        max_up: float,
        max_dn: float,
        acc_xy: float,
        acc_z: float,
        approach_gain: float,
        dt: float,
    ) -> Setpoint:
        d = sub(target, self.position)
        dh = math.hypot(d[0], d[1])
        vh = min(max_xy, approach_gain * dh)
        vdx, vdy = (d[0] / dh * vh, d[1] / dh * vh) if dh > 1e-9 else (0.0, 0.0)
        vdz = min(max(approach_gain * d[2], -max_up), max_dn)
        # Velocity follows its demand exponentially (1/smoothing_per_s), capped by the
        # acceleration limit: the acceleration fades out instead of stopping dead, which
        # a vehicle with thrust lag would otherwise overshoot (PX4 limits jerk for this).
        ks = self.smoothing_per_s * dt
        dvx, dvy = (vdx - self.velocity[0]) * ks, (vdy - self.velocity[1]) * ks
        dvh = math.hypot(dvx, dvy)
        if dvh > acc_xy * dt:
            k = acc_xy * dt / dvh
            dvx, dvy = dvx * k, dvy * k
        dvz = min(max((vdz - self.velocity[2]) * ks, -acc_z * dt), acc_z * dt)
        self.velocity = (self.velocity[0] + dvx, self.velocity[1] + dvy, self.velocity[2] + dvz)
        self.position = add(self.position, scale(self.velocity, dt))
        accel = (dvx / dt, dvy / dt, dvz / dt) if dt > 0.0 else ZERO
        return Setpoint(position=self.position, velocity=self.velocity, acceleration=accel)
