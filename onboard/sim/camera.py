"""The simulated autopilot's camera_trigger module: DO_DIGICAM_CONTROL answered only when
TRIG_MODE was set at boot (otherwise nobody acks, as on PX4), and each shot reported with
CAMERA_TRIGGER and CAMERA_IMAGE_CAPTURED unless the camera-silent fault is on."""

from __future__ import annotations

import time

from onboard.sim.context import SimContext
from onboard.sim.records import TriggerRecord


class SimCamera:
    def __init__(self, ctx: SimContext) -> None:
        self._ctx = ctx
        self._seq = 0
        self.log: list[TriggerRecord] = []

    def running(self) -> bool:
        """PX4 starts camera_trigger at boot only if TRIG_MODE is set then."""
        return int(self._ctx.boot_values["TRIG_MODE"]) != 0

    def trigger(self) -> None:
        ctx = self._ctx
        st = ctx.vehicle
        self._seq += 1
        feedback = not ctx.faults.camera_silent
        self.log.append(TriggerRecord(ctx.t, self._seq, st.position, st.velocity, feedback))
        if not feedback:
            return
        now_us = int(time.time() * 1e6)
        ctx.tx.camera_trigger_send(now_us, self._seq)
        lat, lon, alt = ctx.geodetic(st.position)
        ctx.tx.camera_image_captured_send(
            ctx.boot_ms(),
            now_us,
            0,
            int(lat * 1e7),
            int(lon * 1e7),
            int(alt * 1000),
            int(-st.position[2] * 1000),
            list(st.body.q),
            self._seq - 1,
            1,
            b"",
        )
