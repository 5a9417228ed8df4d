"""PX4's MAVLink parameter protocol on the simulated autopilot: PARAM_REQUEST_LIST,
PARAM_REQUEST_READ and PARAM_SET against PX4's table (``onboard.sim.params``), with
bytewise int encoding, refused values echoed back unchanged, and SIH_* updates re-read
into the airframe as SIH does."""

from __future__ import annotations

import struct

from onboard.sim import mav
from onboard.sim.airframe import Airframe
from onboard.sim.context import SimContext
from onboard.sim.params import (
    MAV_PARAM_TYPE_INT32,
    PX4_PARAMETERS,
    check_param_value,
    decode_param_bytes,
    encode_param_value,
)

_NAMES = list(PX4_PARAMETERS)


def _param_name(msg: mav.ParamRequest) -> str:
    return msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""


def _received_value(msg: mav.ParamRequest, ptype: int) -> float:
    """The value of a PARAM_SET, read bytewise from the frame (PX4's encoding) when the
    frame has it, else from the float field."""
    buf = msg.get_msgbuf()
    header = 10 if buf[0] == 0xFD else 6
    raw = bytes(buf[header : header + 4]) if len(buf) >= header + 4 else b""
    if len(raw) == 4:
        return decode_param_bytes(ptype, raw)
    value = float(msg.param_value)
    if ptype == MAV_PARAM_TYPE_INT32:
        value = float(struct.unpack("<i", struct.pack("<f", value))[0])
    return value


class ParamServer:
    def __init__(self, ctx: SimContext) -> None:
        self._ctx = ctx

    def _for_us(self, msg: mav.ParamRequest) -> bool:
        return msg.target_system in (0, self._ctx.params.system_id)

    def send_all(self, msg: mav.ParamRequest) -> None:
        if self._for_us(msg):
            for i, name in enumerate(_NAMES):
                self.send(name, i)

    def read(self, msg: mav.ParamRequest) -> None:
        if not self._for_us(msg):
            return
        name = _param_name(msg)
        if msg.param_index >= 0:
            if msg.param_index < len(_NAMES):
                self.send(_NAMES[msg.param_index], msg.param_index)
            return
        if name in PX4_PARAMETERS:
            self.send(name, _NAMES.index(name))

    def set(self, msg: mav.ParamRequest) -> None:
        if not self._for_us(msg):
            return
        ctx = self._ctx
        name = _param_name(msg)
        if name not in PX4_PARAMETERS:
            return  # PX4 ignores unknown names (no PARAM_VALUE: the client times out)
        ptype, _ = PX4_PARAMETERS[name]
        value = _received_value(msg, ptype)
        try:
            check_param_value(name, value)
            if name.startswith("SIH_"):
                # SIH re-reads its airframe on a parameter update; refuse one that
                # cannot fly (the old value is echoed, as for any rejected set).
                frame = Airframe.from_params({**ctx.param_values, name: value})
        except ValueError:
            pass
        else:
            ctx.param_values[name] = value
            if name.startswith("SIH_"):
                ctx.vehicle.set_airframe(frame)
        self.send(name, _NAMES.index(name))

    def send(self, name: str, index: int) -> None:
        ptype, _ = PX4_PARAMETERS[name]
        self._ctx.tx.param_value_send(
            name.encode(),
            encode_param_value(ptype, self._ctx.param_values[name]),
            ptype,
            len(PX4_PARAMETERS),
            index,
        )
