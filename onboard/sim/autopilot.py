"""``SimulatedAutopilot``: a PX4 v1.16 SITL look-alike speaking MAVLink 2 over UDP.

It behaves, as seen by MAVSDK 4.1, like PX4 SITL with the SIH quadrotor: it sends from its
UDP port (14580) to the offboard API port (14540) where MAVSDK listens with ``udpin://``,
with PX4's heartbeat and custom modes, its health timings, its telemetry rates, its
command acks, its offboard failsafe (with PX4's EVENT) and its camera-trigger gating.

This class is the public face and the clock; each concern is a module of its own:
``link`` (UDP and MAVLink framing), ``commands`` (COMMAND_LONG/INT), ``param_server``,
``offboard`` (setpoints in), ``flight`` (modes, arming, failsafes), ``telemetry_out``
(what it streams), ``camera`` and ``faults``, all over one ``context.SimContext``; the
flight itself is SIH's quadrotor under PX4 v1.16's control cascade (``physics``).

One background thread does everything: a 250 Hz physics clock on absolute monotonic
deadlines, telemetry on per-message schedules, and the UDP socket read with a timeout up
to the next deadline, so timing stays honest under the GIL while test code and MAVSDK
run in the same process. Public methods are thread-safe (one lock).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from typing import cast

from onboard.sim import faults, mav
from onboard.sim import modes as px4modes
from onboard.sim.camera import SimCamera
from onboard.sim.commands import CommandHandler
from onboard.sim.context import SimContext
from onboard.sim.estimator import GnssInsEstimator
from onboard.sim.events import Event
from onboard.sim.flight import FlightLogic
from onboard.sim.link import Address, SimLink, check_addresses
from onboard.sim.offboard import OffboardInput
from onboard.sim.param_server import ParamServer
from onboard.sim.params import PX4_PARAMETERS, SimParams, check_param_value
from onboard.sim.physics import ZERO, Multicopter
from onboard.sim.records import (
    CommandRecord,
    ReceivedSetpoint,
    SimSnapshot,
    TriggerRecord,
)
from onboard.sim.telemetry_out import TelemetryStream

_MAX_CATCHUP_STEPS = 50


def _boot_param_values(boot_params: dict[str, float] | None) -> dict[str, float]:
    """PX4's table at its defaults with ``boot_params`` in force (names case-insensitive)."""
    values: dict[str, float] = {n: d for n, (_t, d) in PX4_PARAMETERS.items()}
    for name, value in (boot_params or {}).items():
        key = name.upper()
        check_param_value(key, float(value))
        values[key] = float(value)
    return values


class SimulatedAutopilot:
    """A PX4 v1.16 SITL look-alike on UDP; see the module docstring.

    ``local_port`` 0 picks a free port (tests); ``target`` is where MAVSDK listens
    (``udpin://``). ``boot_params`` are PX4 parameters in force from boot, e.g.
    ``{"TRIG_MODE": 1}``.
    """

    def __init__(
        self,
        params: SimParams | None = None,
        local_port: int = 14580,
        target: tuple[str, int] = ("127.0.0.1", 14540),
        boot_params: dict[str, float] | None = None,
        bind_host: str = "127.0.0.1",
    ) -> None:
        self.params = params or SimParams()
        self.target: Address = check_addresses(target, local_port)
        values = _boot_param_values(boot_params)
        p = self.params
        self._link = SimLink(bind_host, local_port, self.target, p.system_id, p.component_id)
        self.local_port = self._link.local_port
        seed = p.sensor_noise_seed
        estimator = None if seed is None else GnssInsEstimator(values, seed)
        self._ctx = SimContext(p, values, Multicopter(values, estimator=estimator), self._link.tx)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="px4-sim", daemon=True)
        self.rx_error: BaseException | None = None
        self._wire(self._ctx)

    def _wire(self, ctx: SimContext) -> None:
        """The parts, each over the one context, and the records tests read."""
        self._telemetry = TelemetryStream(ctx, self.local_port)
        self._offboard = OffboardInput(ctx)
        self._flight = FlightLogic(ctx, self._offboard, self._telemetry.send_event)
        self._camera = SimCamera(ctx)
        self._params = ParamServer(ctx)
        self._commands = CommandHandler(
            ctx, self._flight, self._telemetry, self._camera, self.local_port
        )
        self.setpoint_log: list[ReceivedSetpoint] = self._offboard.log
        self.command_log: list[CommandRecord] = self._commands.log
        self.trigger_log: list[TriggerRecord] = self._camera.log
        self.mode_log: list[tuple[float, str]] = self._flight.mode_log
        self.armed_log: list[tuple[float, bool]] = self._flight.armed_log
        self.event_log: list[tuple[float, Event]] = self._telemetry.event_log
        self._dispatch: dict[str, Callable[[mav.Message], None]] = {
            "SET_POSITION_TARGET_LOCAL_NED": lambda m: self._on_setpoint(
                cast(mav.SetPositionTargetLocalNed, m)
            ),
            "COMMAND_LONG": lambda m: self._commands.on_command_long(cast(mav.CommandLong, m)),
            "COMMAND_INT": lambda m: self._commands.on_command_int(cast(mav.CommandInt, m)),
            "PARAM_REQUEST_READ": lambda m: self._params.read(cast(mav.ParamRequest, m)),
            "PARAM_REQUEST_LIST": lambda m: self._params.send_all(cast(mav.ParamRequest, m)),
            "PARAM_SET": lambda m: self._params.set(cast(mav.ParamRequest, m)),
            "TIMESYNC": lambda m: self._on_timesync(cast(mav.Timesync, m)),
            "PING": lambda m: self._on_ping(cast(mav.Ping, m)),
            "MISSION_REQUEST_LIST": lambda m: self._on_mission_list(cast(mav.MissionRequest, m)),
            "MISSION_CLEAR_ALL": lambda m: self._on_mission_clear(cast(mav.MissionRequest, m)),
        }

    # ------------------------------------------------------------------ lifecycle

    @property
    def mavsdk_url(self) -> str:
        """Where the MAVSDK side must listen: ``udpin://HOST:PORT`` of ``target``."""
        return f"udpin://{self.target[0]}:{self.target[1]}"

    def start(self) -> SimulatedAutopilot:
        """Boot: the first heartbeat goes out now; returns at once."""
        if self._thread.ident is not None:
            raise RuntimeError("SimulatedAutopilot already started")
        self._link.open_clock()
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.ident is not None:
            self._thread.join(timeout=5.0)
        self._link.close()

    def __enter__(self) -> SimulatedAutopilot:
        if self._thread.ident is None:
            self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ fault injection

    def drop_link(self, seconds: float) -> None:
        """No MAVLink in or out for ``seconds`` (a radio or cable drop)."""
        duration = faults.check_link_drop(seconds)
        with self._lock:
            self._link.drop(duration)

    def refuse_offboard(self, refuse: bool = True) -> None:
        """DO_SET_MODE OFFBOARD is acked MAV_RESULT_DENIED while set."""
        with self._lock:
            self._ctx.faults.refuse_offboard = bool(refuse)

    def refuse_arming(self, reason: str | None = faults.DEFAULT_ARMING_REFUSAL) -> None:
        """Arm commands acked MAV_RESULT_DENIED, with ``reason`` as a STATUSTEXT the way PX4
        explains a refusal its health report did not show; ``None`` clears the fault."""
        with self._lock:
            self._ctx.faults.refuse_arming = None if reason is None else str(reason)

    def stall_takeoff(self, stall: bool = True) -> None:
        """TAKEOFF is accepted but the motors never lift the vehicle (a failed ESC, a
        tangled prop): it stays on the ground in TAKEOFF, armed, until told otherwise."""
        with self._lock:
            self._ctx.faults.stall_takeoff = bool(stall)

    def pilot_switch_mode(self, mode: str = "POSCTL") -> None:
        """As if the pilot flipped the RC mode switch: RC is present from now on."""
        name = mode.upper()
        if name not in px4modes.FLOWN_MODES:
            raise ValueError(
                f"pilot_switch_mode: {mode!r} is not a flown mode ({sorted(px4modes.FLOWN_MODES)})"
            )
        with self._lock:
            self._ctx.flight.rc_present = True
            self._flight.set_mode(name, user=True)

    def set_wind(
        self,
        mean_ned: Sequence[float] = ZERO,
        gust_ned: Sequence[float] = ZERO,
        gust_start_s: float = float("inf"),
        gust_duration_s: float = 0.0,
    ) -> None:
        """Constant wind plus one gust, starting ``gust_start_s`` after this call (m/s NED)."""
        with self._lock:
            self._ctx.faults.wind = faults.wind_from(
                self._ctx.t, mean_ned, gust_ned, gust_start_s, gust_duration_s
            )

    def set_battery_percent(self, percent: float) -> None:
        value = faults.check_battery_percent(percent)
        with self._lock:
            self._ctx.battery = value

    def camera_silent(self, silent: bool = True) -> None:
        """Trigger commands still acked, but no CAMERA_TRIGGER / IMAGE_CAPTURED feedback."""
        with self._lock:
            self._ctx.faults.camera_silent = bool(silent)

    # ------------------------------------------------------------------ observation

    def snapshot(self) -> SimSnapshot:
        with self._lock:
            ctx, f, st = self._ctx, self._ctx.flight, self._ctx.vehicle
            return SimSnapshot(
                time_s=ctx.t,
                wind_ned=ctx.faults.wind.at(ctx.t),
                position_ned=st.position,
                velocity_ned=st.velocity,
                acceleration_ned=st.acceleration,
                attitude_rpy=st.attitude_rpy,
                armable=ctx.armable(),
                local_position_ok=ctx.local_ok(),
                global_position_ok=ctx.global_ok(),
                mode=f.mode,
                armed=f.armed,
                landed=f.landed,
                offboard_failsafe=f.offboard_failsafe,
                rc_present=f.rc_present,
                link_up=self._link.up(),
                battery_percent=ctx.battery,
                setpoints_received=len(self.setpoint_log),
                last_setpoint=self.setpoint_log[-1] if self.setpoint_log else None,
                triggers=len(self.trigger_log),
            )

    def param(self, name: str) -> float:
        """The stored value of a PX4 parameter (what PARAM_REQUEST_READ returns)."""
        with self._lock:
            return self._ctx.param_values[name.upper()]

    def effective_param(self, name: str) -> float:
        """The value the autopilot acts on (boot value for boot-only parameters)."""
        with self._lock:
            return self._ctx.p(name.upper())

    @property
    def _state(self) -> Multicopter:
        """The airframe and its controllers (white-box tests read its parameters)."""
        return self._ctx.vehicle

    # ------------------------------------------------------------------ the thread

    def _run(self) -> None:
        next_phys = self._link.started_mono
        dt = self._flight.dt
        while not self._stop.is_set():
            now = time.monotonic()
            steps = 0
            with self._lock:
                while now >= next_phys and steps < _MAX_CATCHUP_STEPS:
                    self._flight.step()
                    next_phys += dt
                    steps += 1
                if steps >= _MAX_CATCHUP_STEPS:
                    # Starved (debugger, suspended process): resync instead of bursting.
                    next_phys = now + dt
                    self._ctx.t = now - self._link.started_mono
                if self._link.up():
                    self._telemetry.send_due()
            wait = next_phys - time.monotonic()
            self._link.receive(max(wait, 0.0), self._stop.is_set, self._handle_datagram)

    def _handle_datagram(self, data: bytes) -> None:
        with self._lock:
            if not self._link.up():
                return
            for msg in self._link.parse(data):
                handler = self._dispatch.get(msg.get_type())
                if handler is None:
                    continue
                try:
                    handler(msg)
                except Exception as exc:  # keep flying; a bad message must not kill the autopilot
                    self.rx_error = exc

    # ------------------------------------------------------------------ MAVLink in

    def _for_us(self, target_system: int) -> bool:
        return target_system in (0, self.params.system_id)

    def _on_setpoint(self, msg: mav.SetPositionTargetLocalNed) -> None:
        if self._for_us(msg.target_system):
            self._offboard.receive(msg)

    def _on_timesync(self, msg: mav.Timesync) -> None:
        if msg.tc1 == 0:
            self._ctx.tx.timesync_send(int(self._ctx.t * 1e9), msg.ts1)

    def _on_ping(self, msg: mav.Ping) -> None:
        if msg.target_system == 0:
            self._ctx.tx.ping_send(
                msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
            )

    def _on_mission_list(self, msg: mav.MissionRequest) -> None:
        if self._for_us(msg.target_system):
            self._ctx.tx.mission_count_send(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type
            )

    def _on_mission_clear(self, msg: mav.MissionRequest) -> None:
        self._ctx.tx.mission_ack_send(
            msg.get_srcSystem(), msg.get_srcComponent(), mav.MAV_MISSION_ACCEPTED, msg.mission_type
        )


__all__ = ["SimulatedAutopilot"]
