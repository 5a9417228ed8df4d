"""COMMAND_LONG and COMMAND_INT on the simulated autopilot: PX4's answer to each command
(accepted, temporarily rejected, denied, unsupported, or no ack at all), the action it
takes, and the replies that follow the ack (REQUEST_MESSAGE, capabilities, a photo)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from onboard.sim import mav
from onboard.sim import modes as px4modes
from onboard.sim.camera import SimCamera
from onboard.sim.context import SimContext
from onboard.sim.flight import FlightLogic
from onboard.sim.records import CommandRecord
from onboard.sim.telemetry_out import TelemetryStream, send_autopilot_version

FORCE_MAGIC = 21196  # param2 of ARM_DISARM that overrides checks (PX4 and MAVSDK use it)

Params = tuple[float, ...]


def as_int(x: float, default: int = -1) -> int:
    """A command parameter as an integer; MAVSDK sends NaN for "unused"."""
    return round(x) if math.isfinite(x) else default


def long_params(msg: mav.CommandLong) -> Params:
    return (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)


def int_params(msg: mav.CommandInt) -> Params:
    """param1..7 of a COMMAND_INT, its x/y (degE7) as degrees like COMMAND_LONG's."""
    return (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)


@dataclass
class CommandHandler:
    """Acks and acts on commands (see the module docstring); ``log`` holds every one."""

    ctx: SimContext
    flight: FlightLogic
    telemetry: TelemetryStream
    camera: SimCamera
    local_port: int
    log: list[CommandRecord] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._handlers: dict[int, Callable[[Params], int | None]] = {
            mav.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            mav.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda _p: mav.MAV_RESULT_ACCEPTED,
            mav.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            mav.MAV_CMD_DO_SET_MODE: lambda p: self._set_mode(as_int(p[1]), as_int(p[2], 0)),
            mav.MAV_CMD_NAV_TAKEOFF: self._takeoff,
            mav.MAV_CMD_NAV_LAND: lambda _p: self._enter("LAND"),
            mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda _p: self._enter("RTL"),
            mav.MAV_CMD_DO_REPOSITION: self._reposition,
            mav.MAV_CMD_DO_CHANGE_SPEED: self._change_speed,
            mav.MAV_CMD_DO_DIGICAM_CONTROL: self._camera_command,
            mav.MAV_CMD_DO_TRIGGER_CONTROL: self._camera_command,
        }

    def for_us(self, target_system: int, target_component: int) -> bool:
        p = self.ctx.params
        return target_system in (0, p.system_id) and target_component in (0, p.component_id)

    def on_command_long(self, msg: mav.CommandLong) -> None:
        if self.for_us(msg.target_system, msg.target_component):
            self._on_command(msg, msg.command, long_params(msg))

    def on_command_int(self, msg: mav.CommandInt) -> None:
        if self.for_us(msg.target_system, msg.target_component):
            self._on_command(msg, msg.command, int_params(msg))

    def _on_command(self, msg: mav.Message, cmd: int, p: Params) -> None:
        handler = self._handlers.get(cmd)
        result = handler(p) if handler is not None else mav.MAV_RESULT_UNSUPPORTED
        self._ack(msg, cmd, result, p)
        # Replies that follow the ack (PX4 answers REQUEST_MESSAGE after acking it).
        if cmd == mav.MAV_CMD_REQUEST_MESSAGE and result == mav.MAV_RESULT_ACCEPTED:
            self.telemetry.send_now(as_int(p[0]))
        elif cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES and result == 0:
            send_autopilot_version(self.ctx, self.local_port)
        elif cmd == mav.MAV_CMD_DO_DIGICAM_CONTROL and result == 0 and p[4] == 1:
            self.camera.trigger()

    def _ack(self, msg: mav.Message, command: int, result: int | None, params: Params) -> None:
        src_system, src_component = msg.get_srcSystem(), msg.get_srcComponent()
        self.log.append(
            CommandRecord(self.ctx.t, command, params, result, src_system, src_component)
        )
        if result is not None:
            self.ctx.tx.command_ack_send(command, result, 0, 0, src_system, src_component)

    # ------------------------------------------------------------------ the commands

    def _set_message_interval(self, p: Params) -> int:
        return self.telemetry.set_interval(as_int(p[0]), p[1])

    def _request_message(self, p: Params) -> int:
        msg_id = as_int(p[0])
        if not self.telemetry.can_send(msg_id):
            return mav.MAV_RESULT_UNSUPPORTED
        if msg_id == mav.MSG_HOME_POSITION and not self.ctx.local_ok():
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        return mav.MAV_RESULT_ACCEPTED

    def _arm_disarm(self, p: Params) -> int:
        ctx, f = self.ctx, self.ctx.flight
        force = as_int(p[1]) == FORCE_MAGIC
        if p[0] >= 0.5:
            if f.armed:
                return mav.MAV_RESULT_ACCEPTED
            refusal = ctx.faults.refuse_arming
            if refusal is not None and not force:
                ctx.tx.statustext_send(mav.MAV_SEVERITY_CRITICAL, refusal.encode()[:50])
                return mav.MAV_RESULT_DENIED
            if not (ctx.armable() or force):
                return mav.MAV_RESULT_TEMPORARILY_REJECTED
            if not (self.flight.mode_allows_arming() or force):
                return mav.MAV_RESULT_TEMPORARILY_REJECTED
            self.flight.set_armed(True)
            return mav.MAV_RESULT_ACCEPTED
        if not f.armed:
            return mav.MAV_RESULT_ACCEPTED
        if not f.landed and not force:
            return mav.MAV_RESULT_DENIED
        self.flight.set_armed(False)
        return mav.MAV_RESULT_ACCEPTED

    def _set_mode(self, main: int, sub: int) -> int:
        ctx = self.ctx
        name = px4modes.mode_from_custom(main, sub)
        if name is None or name not in px4modes.FLOWN_MODES:
            return mav.MAV_RESULT_DENIED
        if name == "OFFBOARD" and ctx.faults.refuse_offboard:
            return mav.MAV_RESULT_DENIED
        # UserModeIntention::change: always allowed while disarmed (arming is refused
        # later if the mode cannot run); when armed, only a mode that can run.
        if ctx.flight.armed and not self.flight.mode_can_run(name):
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        if name == "TAKEOFF":
            ctx.flight.takeoff_target_z = -max(ctx.p("MIS_TAKEOFF_ALT"), 1.0)
        return self._enter(name)

    def _enter(self, mode: str) -> int:
        self.flight.set_mode(mode, user=True)
        return mav.MAV_RESULT_ACCEPTED

    def _takeoff(self, p: Params) -> int:
        ctx = self.ctx
        if not ctx.flight.armed:
            return mav.MAV_RESULT_DENIED
        alt = ctx.p("MIS_TAKEOFF_ALT")
        if math.isfinite(p[6]):
            alt = p[6] - ctx.params.home_alt_m
        ctx.flight.takeoff_target_z = -max(alt, 1.0)
        return self._enter("TAKEOFF")

    def _reposition(self, p: Params) -> int:
        ctx = self.ctx
        lat, lon, alt = p[4], p[5], p[6]
        if not ctx.flight.armed or ctx.flight.landed:
            return mav.MAV_RESULT_DENIED
        cur = ctx.vehicle.position
        n, e = ctx.ned(lat, lon) if math.isfinite(lat) and math.isfinite(lon) else cur[:2]
        d = -(alt - ctx.params.home_alt_m) if math.isfinite(alt) else cur[2]
        self.flight.set_mode("HOLD", user=True)
        ctx.flight.hold_target = (float(n), float(e), float(d))
        return mav.MAV_RESULT_ACCEPTED

    def _change_speed(self, p: Params) -> int:
        ctx = self.ctx
        if p[1] > 0:
            ctx.param_values["MPC_XY_CRUISE"] = min(p[1], ctx.p("MPC_XY_VEL_MAX"))
        return mav.MAV_RESULT_ACCEPTED

    def _camera_command(self, _p: Params) -> int | None:
        if not self.camera.running():
            return None  # camera_trigger is not running: nobody answers
        return mav.MAV_RESULT_ACCEPTED
