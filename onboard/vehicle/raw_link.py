"""Raw MAVLink and parameters through MAVSDK: COMMAND_LONG with its COMMAND_ACK, the
messages MAVSDK has no plugin for (CAMERA_TRIGGER...), and parameter reads."""

from __future__ import annotations

import asyncio
import json
import logging
import math
from collections.abc import AsyncGenerator, Awaitable, Callable, Sequence
from typing import Any

from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkDirectError
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkMessage as RawMavlinkMessage
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.param import ParamError as MavsdkParamError

from onboard.vehicle.mavsdk_calls import bounded_call, result_name
from onboard.vehicle.protocol import (
    Clock,
    CommandAck,
    CommandTimeout,
    MavlinkMessage,
    ParamError,
)

log = logging.getLogger("onboard.vehicle.link")


def command_long_message(
    command: int, params: Sequence[float], target_system: int, target_component: int
) -> RawMavlinkMessage:
    """COMMAND_LONG as MavlinkDirect takes it (JSON fields; floats stay floats)."""
    values = [float(p) for p in params] + [0.0] * (7 - len(params))
    if len(values) != 7 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"command {command}: need up to 7 finite params, got {params}")
    fields: dict[str, Any] = {
        "target_system": target_system,
        "target_component": int(target_component),
        "command": int(command),
        "confirmation": 0,
    }
    # Floats stay floats in the JSON ("1.0"), so MAVSDK sets the float fields.
    fields.update({f"param{i + 1}": v for i, v in enumerate(values)})
    return RawMavlinkMessage(
        message_name="COMMAND_LONG",
        target_system_id=target_system,
        target_component_id=int(target_component),
        fields_json=json.dumps(fields),
    )


class RawLink:
    """MavlinkDirect and Param plugins of one system (see the module docstring)."""

    def __init__(
        self,
        direct: MavlinkDirectAsync,
        param: ParamAsync,
        target_system: int,
        clock: Clock,
        command_timeout_s: float,
    ) -> None:
        self._direct = direct
        self._param = param
        self._target_system = target_system
        self._clock = clock
        self._timeout_s = command_timeout_s

    async def command_long(
        self, command: int, params: Sequence[float], target_component: int = 1
    ) -> CommandAck:
        """COMMAND_LONG through MavlinkDirect, waiting for its COMMAND_ACK."""
        message = command_long_message(command, params, self._target_system, target_component)
        ack = await bounded_call(
            f"command {command}",
            lambda: self._direct.send_command(message),
            self._timeout_s,
            errors=(MavlinkDirectError,),
        )
        ack_fields = json.loads(ack.fields_json or "{}")
        return CommandAck(
            command=int(ack_fields.get("command", command)),
            result=int(ack_fields.get("result", -1)),
            result_param2=int(ack_fields.get("result_param2", 0)),
        )

    async def mavlink_messages(self, name: str) -> AsyncGenerator[MavlinkMessage, None]:
        """Every incoming MAVLink message called ``name`` (e.g. ``CAMERA_TRIGGER``)."""
        stream = self._direct.subscribe_message(name)
        try:
            async for raw in stream:
                try:
                    fields = json.loads(raw.fields_json or "{}")
                except ValueError:
                    log.warning("undecodable %s fields: %r", name, raw.fields_json)
                    continue
                yield MavlinkMessage(
                    name=raw.message_name,
                    system_id=raw.system_id,
                    component_id=raw.component_id,
                    fields=fields,
                    time_s=self._clock.monotonic(),
                )
        finally:
            await stream.aclose()

    async def get_param_int(self, name: str) -> int:
        return int(await self._get_param(name, self._param.get_param_int))

    async def get_param_float(self, name: str) -> float:
        return float(await self._get_param(name, self._param.get_param_float))

    async def _get_param(self, name: str, get: Callable[[str], Awaitable[float]]) -> float:
        try:
            return await asyncio.wait_for(get(name), timeout=self._timeout_s)
        except asyncio.TimeoutError:
            raise CommandTimeout(f"read parameter {name}", self._timeout_s) from None
        except MavsdkParamError as error:
            raise ParamError(name, result_name(error)) from None
