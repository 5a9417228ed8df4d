"""Offboard setpoints as PX4's mavlink_receiver takes them: SET_POSITION_TARGET_LOCAL_NED
decoded (ignore bits and NaN mean "not controlled"), body-frame velocities rotated into
NED, unsupported frames dropped, and the time of the last one kept for the offboard
failsafe (COM_OF_LOSS_T)."""

from __future__ import annotations

import collections
import math

from onboard.sim import mav
from onboard.sim.context import SimContext
from onboard.sim.physics import Setpoint, Vec3
from onboard.sim.records import ReceivedSetpoint

Axes = tuple[float | None, float | None, float | None]


def _pick(vec: Vec3, mask: int, first_bit: int) -> Axes:
    """The axes of ``vec`` not ignored by ``mask`` (from ``first_bit`` up) and finite."""
    out: list[float | None] = []
    for i in range(3):
        ignored = bool(mask & (first_bit << i)) or not math.isfinite(vec[i])
        out.append(None if ignored else float(vec[i]))
    return (out[0], out[1], out[2])


def _rotate_yaw(vec: Vec3, yaw: float) -> Vec3:
    c, s = math.cos(yaw), math.sin(yaw)
    return (c * vec[0] - s * vec[1], s * vec[0] + c * vec[1], vec[2])


class OffboardInput:
    """The setpoints received, the one in force, and when the last arrived."""

    def __init__(self, ctx: SimContext) -> None:
        self._ctx = ctx
        self._buffer: collections.deque[tuple[float, Setpoint, float | None]] = collections.deque()
        self.applied: Setpoint | None = None
        self.last_rx_s = -math.inf
        self.log: list[ReceivedSetpoint] = []

    def receive(self, msg: mav.SetPositionTargetLocalNed) -> None:
        ctx = self._ctx
        m = msg.type_mask
        frame = msg.coordinate_frame
        pos: Vec3 = (msg.x, msg.y, msg.z)
        vel: Vec3 = (msg.vx, msg.vy, msg.vz)
        acc: Vec3 = (msg.afx, msg.afy, msg.afz)
        # As received, fields in the message's order (the frame's own, ignore bits and all).
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        self.log.append(ReceivedSetpoint(ctx.t, m, frame, pos, vel, acc, msg.yaw, *source))
        if frame == mav.MAV_FRAME_BODY_NED:
            vel = _rotate_yaw(vel, ctx.flight.yaw)
            acc = _rotate_yaw(acc, ctx.flight.yaw)
            pos = (math.nan, math.nan, math.nan)
            m |= 0b111
        elif frame != mav.MAV_FRAME_LOCAL_NED:
            return  # PX4 ignores frames it does not support for this message
        yaw_ok = not (m & mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE)
        sp = Setpoint(
            position=_pick(pos, m, mav.POSITION_TARGET_TYPEMASK_X_IGNORE),
            velocity=_pick(vel, m, mav.POSITION_TARGET_TYPEMASK_VX_IGNORE),
            acceleration=_pick(acc, m, mav.POSITION_TARGET_TYPEMASK_AX_IGNORE),
            yaw=msg.yaw if yaw_ok and math.isfinite(msg.yaw) else None,
        )
        self.last_rx_s = ctx.t
        self._buffer.append((ctx.t, sp, sp.yaw))
        # Keep only what the delay line still needs (plus the one being applied).
        horizon = ctx.t - 1.0
        while len(self._buffer) > 1 and self._buffer[0][0] < horizon:
            self._apply(self._buffer.popleft())

    def take(self) -> Setpoint | None:
        """In OFFBOARD: mavlink_receiver publishes each setpoint as trajectory_setpoint at
        once, so everything received is applied; the latest is in force."""
        while self._buffer:
            self._apply(self._buffer.popleft())
        return self.applied

    def _apply(self, item: tuple[float, Setpoint, float | None]) -> None:
        _t_rx, sp, yaw = item
        self.applied = sp
        if yaw is not None:
            self._ctx.flight.yaw = yaw
