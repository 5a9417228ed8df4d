"""The flight logic of the simulated autopilot: PX4's commander and navigator as seen
from outside. Modes and their setpoints (TAKEOFF, HOLD, POSCTL, LAND, RTL, OFFBOARD),
arming and auto-disarm, land detection, the battery, and the offboard failsafe (PX4's
EVENT, then COM_OBL_RC_ACT's mode, and back to OFFBOARD when setpoints return).

It runs once per physics step under the autopilot's lock.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from onboard.sim import modes as px4modes
from onboard.sim.context import SimContext
from onboard.sim.events import Event, offboard_loss_event
from onboard.sim.offboard import OffboardInput
from onboard.sim.physics import AutoGenerator, Setpoint, Vec3
from onboard.sim.takeoff import TakeoffState

#: navigator's braking delay in preproject_stop_point: 0.6 MPC_JERK_AUTO / MPC_JERK_AUTO
STOP_ACCEL_DELAY_S = 0.6
#: FlightTaskAuto::reActivate on the ground: the trajectory restarts at 0.7 m/s down
TAKEOFF_RESET_VZ_M_S = 0.7


class FlightLogic:
    """Modes, arming and failsafes over a ``SimContext`` (see the module docstring)."""

    def __init__(
        self, ctx: SimContext, offboard: OffboardInput, send_event: Callable[[Event], None]
    ) -> None:
        self._ctx = ctx
        self._offboard = offboard
        self._send_event = send_event
        self._gen = AutoGenerator()
        self.dt = 1.0 / ctx.params.physics_rate_hz
        self.mode_log: list[tuple[float, str]] = [(0.0, "HOLD")]
        self.armed_log: list[tuple[float, bool]] = [(0.0, False)]

    # ------------------------------------------------------------------ transitions

    def set_mode(self, name: str, user: bool) -> None:
        """Enter ``name``; ``user`` means a commanded (not failsafe) change, which ends
        any offboard failsafe: PX4 returns to OFFBOARD only while the user's intent is
        still OFFBOARD."""
        ctx, f, st = self._ctx, self._ctx.flight, self._ctx.vehicle
        if user:
            f.offboard_failsafe = False
            f.regain_since_s = None
            if name not in px4modes.PREVENT_ARMING:
                f.mode_after_disarm = name
        if name == f.mode and name != "TAKEOFF":
            return
        f.mode = name
        self.mode_log.append((ctx.t, name))
        self._gen.reset(st.position, st.velocity)
        if name == "HOLD":
            n, e = self._stop_point()
            f.hold_target = (n, e, st.position[2])
        elif name == "POSCTL":
            f.hold_target = self._braking_point()
        elif name == "LAND":
            f.land_target_xy = self._stop_point()
        elif name == "RTL":
            f.rtl_phase = "climb"
            f.rtl_alt_z = -self._rtl_return_altitude()
        elif name == "OFFBOARD":
            self._offboard.applied = None

    def set_armed(self, armed: bool) -> None:
        ctx, f = self._ctx, self._ctx.flight
        if f.armed == armed:
            return
        f.armed = armed
        self.armed_log.append((ctx.t, armed))
        if armed:
            f.armed_at_s = ctx.t
            f.took_off = False
        else:
            f.landed_at_s = None
            # Commander's onDisarm: the failsafe lets go and the user's last mode that does
            # not prevent arming comes back (after a LAND from OFFBOARD: OFFBOARD).
            f.offboard_failsafe = False
            f.regain_since_s = None
            self.set_mode(f.mode_after_disarm, user=False)
        ctx.vehicle.reset_controllers()

    def mode_can_run(self, name: str) -> bool:
        """Whether PX4 could fly mode ``name`` now (mode_requirements.cpp): OFFBOARD needs a
        recent setpoint, position mode manual control, the auto modes a global position."""
        ctx = self._ctx
        if name == "OFFBOARD":
            return ctx.t - self._offboard.last_rx_s <= ctx.p("COM_OF_LOSS_T")
        if name == "POSCTL":
            return ctx.flight.rc_present  # no manual control input
        return name not in ("RTL", "HOLD", "LAND", "TAKEOFF") or ctx.global_ok()

    def mode_allows_arming(self) -> bool:
        """PX4's canArm(nav_state) as far as the mode goes: not in a mode that prevents
        arming, nor in one that could not run (:meth:`mode_can_run`)."""
        mode = self._ctx.flight.mode
        return mode not in px4modes.PREVENT_ARMING and self.mode_can_run(mode)

    def _rtl_return_altitude(self) -> float:
        """RTL's return altitude above home (RTL::calculate_return_alt_from_cone_half_angle,
        rtl.cpp): within NAV_ACC_RAD of home twice the distance; within RTL_MIN_DIST under
        the RTL_CONE_ANG cone, at least 2 NAV_ACC_RAD; beyond it RTL_RETURN_ALT; never below
        the altitude it started at, never above RTL_RETURN_ALT (unless already higher)."""
        p, st = self._ctx.p, self._ctx.vehicle
        current, top = -st.position[2], p("RTL_RETURN_ALT")
        cone_deg, acc_rad = p("RTL_CONE_ANG"), p("NAV_ACC_RAD")
        if cone_deg <= 0:
            return max(current, top)
        dist = math.hypot(st.position[0], st.position[1])
        if dist <= acc_rad:
            alt = 2.0 * dist
        else:
            alt = top
            if dist <= p("RTL_MIN_DIST"):
                cone = math.radians(min(max(cone_deg, 1.0), 89.0))
                alt = min(dist / math.tan(cone), alt)
            alt = max(alt, 2.0 * acc_rad)
        # math::constrain(alt, current, top), lower bound first as PX4's does
        return current if alt < current else min(alt, top)

    def _stop_point(self) -> tuple[float, float]:
        """Where navigator puts HOLD's and LAND's point from speed (Navigator::
        preproject_stop_point): along the course, ``v (v / (2 MPC_ACC_HOR) + 0.6 s)``; the
        0.6 s is the acceleration's delay (0.6 MPC_JERK_AUTO over MPC_JERK_AUTO). HOLD keeps
        the altitude it was commanded at."""
        st = self._ctx.vehicle
        a = max(self._ctx.p("MPC_ACC_HOR"), 0.5)
        vx, vy = st.velocity[0], st.velocity[1]
        speed = math.hypot(vx, vy)
        if speed < 1e-6:
            return (st.position[0], st.position[1])
        reach = speed / (2 * a) + STOP_ACCEL_DELAY_S
        return (st.position[0] + vx * reach, st.position[1] + vy * reach)

    def _braking_point(self) -> Vec3:
        st = self._ctx.vehicle
        a = max(self._ctx.p("MPC_ACC_HOR"), 0.5)
        vx, vy, vz = st.velocity
        return (
            st.position[0] + vx * abs(vx) / (2 * a),
            st.position[1] + vy * abs(vy) / (2 * a),
            min(st.position[2] + vz * abs(vz) / (2 * a), 0.0),
        )

    # ------------------------------------------------------------------ the step

    def step(self) -> None:
        """One physics step: clock, battery, failsafe, the mode's setpoint, the airframe."""
        ctx, f = self._ctx, self._ctx.flight
        dt = self.dt
        ctx.t += dt
        self._update_battery(dt)
        self._check_offboard(ctx.t)
        sp = self._mode_setpoint() if f.armed else None
        if sp is None:
            self._gen.reset(ctx.vehicle.position, ctx.vehicle.velocity)
        ctx.vehicle.step(
            sp,
            f.yaw,
            dt,
            f.armed,
            ctx.faults.wind.at(ctx.t),
            landed=f.landed,
            want_takeoff=self._want_takeoff(sp),
        )
        self._update_landed(ctx.t)

    def _want_takeoff(self, sp: Setpoint | None) -> bool:
        """``vehicle_constraints.want_takeoff``: in TAKEOFF the navigator's target above;
        otherwise (mc_pos_control's offboard rule) a fresh setpoint that asks to climb: a
        position above the vehicle, an upward velocity or acceleration."""
        ctx, f = self._ctx, self._ctx.flight
        if sp is None:
            return False
        if f.mode == "TAKEOFF":
            return f.takeoff_target_z < ctx.vehicle.position[2]
        if f.mode == "OFFBOARD" and ctx.t - self._offboard.last_rx_s >= 1.0:
            return False
        z, vz, az = sp.position[2], sp.velocity[2], sp.acceleration[2]
        return (
            (z is not None and z < ctx.vehicle.position[2])
            or (vz is not None and vz < 0.0)
            or (az is not None and az < 0.0)
        )

    def _update_battery(self, dt: float) -> None:
        ctx = self._ctx
        p = ctx.params
        rate = p.battery_drain_armed_pct_s if ctx.flight.armed else p.battery_drain_idle_pct_s
        ctx.battery = max(0.0, ctx.battery - rate * dt)

    def _check_offboard(self, t: float) -> None:
        ctx, f = self._ctx, self._ctx.flight
        last_rx = self._offboard.last_rx_s
        loss_t = ctx.p("COM_OF_LOSS_T") + ctx.params.offboard_loss_detect_s
        if f.mode == "OFFBOARD" and f.armed and t - last_rx > loss_t:
            action = int(ctx.p("COM_OBL_RC_ACT"))
            self._send_event(offboard_loss_event(px4modes.custom_mode("OFFBOARD"), action))
            self.set_mode(px4modes.OFFBOARD_LOSS_ACTIONS.get(action, "POSCTL"), user=False)
            f.offboard_failsafe = True
            f.regain_since_s = None
        elif f.offboard_failsafe and f.mode != "OFFBOARD":
            if t - last_rx < 0.1:
                if f.regain_since_s is None:
                    f.regain_since_s = t
                elif t - f.regain_since_s >= ctx.params.offboard_regain_s:
                    f.offboard_failsafe = False
                    f.regain_since_s = None
                    self.set_mode("OFFBOARD", user=False)
            else:
                f.regain_since_s = None

    def _update_landed(self, t: float) -> None:
        ctx, f, st = self._ctx, self._ctx.flight, self._ctx.vehicle
        if not f.armed:
            f.landed = True
            f.ground_contact_since_s = None
            return
        if f.landed:
            self._on_ground_armed(t)
            return
        if st.body.on_ground:
            if f.ground_contact_since_s is None:
                f.ground_contact_since_s = t
            elif t - f.ground_contact_since_s >= ctx.params.land_detect_s:
                f.landed = True
                f.landed_at_s = t
        else:
            f.ground_contact_since_s = None

    def _on_ground_armed(self, t: float) -> None:
        """Lift-off, PX4's auto-disarm when armed but never took off, or after landing."""
        ctx, f, st = self._ctx, self._ctx.flight, self._ctx.vehicle
        if not st.body.on_ground and -st.position[2] > 0.05:
            f.landed = False
            f.took_off = True
            f.ground_contact_since_s = None
            return
        never_took_off = (
            not f.took_off
            and f.mode != "TAKEOFF"
            and t - f.armed_at_s > ctx.p("COM_DISARM_PRFLT") > 0
            and (f.mode != "OFFBOARD" or self._offboard.applied is None)
        )
        landed = f.landed_at_s is not None and t - f.landed_at_s >= ctx.p("COM_DISARM_LAND")
        if never_took_off or landed:
            self.set_armed(False)

    # ------------------------------------------------------------------ mode setpoints

    def _auto_setpoint(
        self,
        target: Vec3,
        max_up: float | None = None,
        max_dn: float | None = None,
        acc_z: float | None = None,
    ) -> Setpoint:
        p = self._ctx.p
        return self._gen.step(
            target,
            max_xy=p("MPC_XY_CRUISE"),
            max_up=p("MPC_Z_VEL_MAX_UP") if max_up is None else max_up,
            max_dn=p("MPC_Z_VEL_MAX_DN") if max_dn is None else max_dn,
            acc_xy=p("MPC_ACC_HOR"),
            acc_z=p("MPC_ACC_DOWN_MAX") if acc_z is None else acc_z,
            approach_gain=self._ctx.params.auto_approach_gain,
            dt=self.dt,
        )

    def _land_speed(self, altitude: float) -> float:
        """PX4's landing descent speed (FlightTaskAuto::_prepareLandSetpoints): fast above
        MPC_LAND_ALT1, MPC_LAND_SPEED below ALT2, and MPC_LAND_CRWL within MPC_LAND_ALT3
        of the ground by the range finder (SIH's, on by default: on PX4 v1.16 SITL the last
        metre took 3.3 s at 0.3 m/s)."""
        p = self._ctx.p
        alt1, alt2 = p("MPC_LAND_ALT1"), p("MPC_LAND_ALT2")
        v_land, v_max = p("MPC_LAND_SPEED"), p("MPC_Z_VEL_MAX_DN")
        range_m = -self._ctx.vehicle.body.position[2]  # flat ground at the take-off height
        if range_m <= p("MPC_LAND_ALT3") and range_m <= p("SIH_DISTSNSR_MAX"):
            return p("MPC_LAND_CRWL")
        if altitude >= alt1:
            return v_max
        if altitude <= alt2 or alt1 <= alt2:
            return v_land
        return v_land + (v_max - v_land) * (altitude - alt2) / (alt1 - alt2)

    def _mode_setpoint(self) -> Setpoint | None:
        """The controller's setpoint for the current mode, or None to stay idle on ground."""
        f = self._ctx.flight
        if f.mode == "OFFBOARD":
            return self._offboard_setpoint()
        if f.landed and f.mode in ("HOLD", "POSCTL", "LAND", "RTL"):
            return None
        if f.mode == "TAKEOFF":
            return self._takeoff_setpoint()
        if f.mode in ("HOLD", "POSCTL"):
            if f.mode == "POSCTL" and not f.rc_present:
                # No pilot sticks: PX4 descends (failsafe in position mode without RC).
                target = (f.hold_target[0], f.hold_target[1], 1.0)
                descent = self._ctx.params.posctl_no_rc_descent_m_s
                return self._auto_setpoint(target, max_dn=descent)
            return self._auto_setpoint(f.hold_target)
        if f.mode == "LAND":
            target = (f.land_target_xy[0], f.land_target_xy[1], 1.0)
            altitude = -self._ctx.vehicle.position[2]
            return self._auto_setpoint(target, max_dn=self._land_speed(altitude))
        if f.mode == "RTL":
            return self._rtl_setpoint()
        return None

    def _offboard_setpoint(self) -> Setpoint | None:
        st = self._ctx.vehicle
        sp = self._offboard.take()
        if sp is None:
            # Entered before the first setpoint cleared the delay line: hold still.
            return None if self._ctx.flight.landed else self._auto_setpoint(self._gen.position)
        self._gen.reset(st.position, st.velocity)
        return sp

    def _takeoff_setpoint(self) -> Setpoint | None:
        """FlightTaskAuto's takeoff: until the controller's ramp starts, the trajectory is
        reset each step to rest at 0.7 m/s *down* (``reActivate``), and from there climbs
        at MPC_TKO_SPEED, accelerating at MPC_TKO_SPEED / MPC_TKO_RAMP_T, with its altitude
        held on the vehicle's, below MPC_LAND_ALT1; above, at MPC_Z_V_AUTO_UP and
        MPC_ACC_UP_MAX (measured on PX4 v1.16 SITL: 1.5 m/s to 10 m, then 2.9 m/s)."""
        ctx, f, st = self._ctx, self._ctx.flight, self._ctx.vehicle
        if f.landed and ctx.faults.stall_takeoff:
            return None
        p = ctx.p
        if st.takeoff.state < TakeoffState.RAMPUP:
            self._gen.reset(st.position, (0.0, 0.0, TAKEOFF_RESET_VZ_M_S))
        target = (self._gen.position[0], self._gen.position[1], f.takeoff_target_z)
        if -st.position[2] < p("MPC_LAND_ALT1"):
            tko_speed, ramp_t = p("MPC_TKO_SPEED"), p("MPC_TKO_RAMP_T")
            acc_up = min(p("MPC_ACC_UP_MAX"), tko_speed / ramp_t) if ramp_t > 0 else tko_speed
            g = self._gen.position
            self._gen.position = (g[0], g[1], st.position[2])  # forceSetPosition
            sp = self._auto_setpoint(target, max_up=tko_speed, acc_z=acc_up)
        else:
            sp = self._auto_setpoint(target, max_up=p("MPC_Z_V_AUTO_UP"), acc_z=p("MPC_ACC_UP_MAX"))
        if abs(st.position[2] - f.takeoff_target_z) < 0.5:
            reference = (self._gen.position, self._gen.velocity)
            self.set_mode("HOLD", user=False)
            f.mode_after_disarm = "HOLD"  # Commander's own change of the user's intention
            f.hold_target = target
            # keep the generator's reference so HOLD continues smoothly to the altitude
            self._gen.reset(*reference)
        return sp

    def _rtl_setpoint(self) -> Setpoint:
        f, st = self._ctx.flight, self._ctx.vehicle
        if f.rtl_phase == "climb":
            target = (self._gen.position[0], self._gen.position[1], f.rtl_alt_z)
            if abs(st.position[2] - f.rtl_alt_z) < 0.5:
                f.rtl_phase = "return"
            return self._auto_setpoint(target)
        if f.rtl_phase == "return":
            if (
                math.hypot(st.position[0], st.position[1]) < 0.5
                and math.hypot(st.velocity[0], st.velocity[1]) < 0.3
            ):
                f.rtl_phase = "land"
            return self._auto_setpoint((0.0, 0.0, f.rtl_alt_z))
        return self._auto_setpoint((0.0, 0.0, 1.0), max_dn=self._land_speed(-st.position[2]))
