"""The service that runs on the drone: the real parts wired to the mission daemon.

MAVSDK to the autopilot (waited for: on the drone it may boot after us), Zenoh to the
ground, MCAP recordings, the camera library, the Foxglove live view, and systemd's notify
protocol and watchdog. On SIGTERM the mission ends safely (hold, the shutdown action) and
the recording is closed before the process exits.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import signal
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING

from onboard.config import Config
from onboard.mission.supervise import cancel_and_wait, supervise, unless_set
from onboard.service.notify import SystemdNotifier
from onboard.service.watchdog import watchdog
from onboard.vehicle.protocol import VehicleError

if TYPE_CHECKING:
    from onboard.mission.daemon import Daemon
    from onboard.mission.ports import Bus
    from onboard.record.live import LiveView
    from onboard.record.writer import McapRecorder, RecordingError
    from onboard.vehicle.link import MavsdkVehicle

log = logging.getLogger("onboard.daemon")

CONNECT_RETRY_S = 2.0
START_SETTLE_S = 2.0


async def _connect(vehicle: MavsdkVehicle, notifier: SystemdNotifier, retry_s: float) -> None:
    """Keep trying until the autopilot answers: on the drone it may boot after us."""
    while True:
        try:
            await vehicle.connect()
            return
        except VehicleError as error:
            log.warning("autopilot not reachable yet: %s", error)
            notifier.status(f"waiting for the autopilot: {error}")
            await asyncio.sleep(retry_s)


def freeze_startup_heap() -> None:
    """Keep the garbage collector's full passes short once everything is loaded.

    A full (generation 2) collection walks every tracked object: with numpy, MAVSDK, Zenoh
    and msgspec loaded that took 15-20 ms on the event loop's thread, measured mid-survey,
    longer when the CPU is shared; the streamer then skips a deadline (a 40 ms gap, 60-100 ms
    in the demo). The startup heap lives as long as the daemon, so ``gc.freeze()`` moves it
    out of the collector's sight; what a mission allocates is still collected as usual.
    """
    gc.collect()
    gc.freeze()
    log.info("startup heap frozen: %d objects out of the collector's passes", gc.get_freeze_count())


async def _vehicle_at_start(daemon: Daemon, settle_s: float = START_SETTLE_S) -> None:
    """Say so when the daemon (re)starts with the vehicle armed or flying, then idle.

    After a crash mid-survey PX4's offboard-loss failsafe has the vehicle (POSCTL, descending
    without RC). A restarted daemon knows nothing of that mission, so it commands nothing:
    taking the vehicle back would fight the failsafe or a pilot. It reports the situation on
    ``status`` and ``events``, and preflight refuses every survey until the vehicle has landed
    and disarmed. ``settle_s`` lets HEARTBEAT and EXTENDED_SYS_STATE (armed, in air) arrive.
    """
    await asyncio.sleep(settle_s)
    try:
        snap = daemon.vehicle.telemetry
        if snap.armed or snap.in_air:
            where = "in the air" if snap.in_air else "armed on the ground"
            message = (
                f"vehicle is {where} in {snap.flight_mode.value} at daemon start: left to PX4 "
                "and the pilot (nothing commanded); surveys are refused until it has landed "
                "and disarmed"
            )
            daemon.event("warning", message)
            daemon.publish_status(message)
    except Exception:  # a report, never a reason to stop serving
        log.exception("could not report the vehicle's state at start")


def _live_view(config: Config) -> LiveView | None:
    """The Foxglove live view when ``[live] enabled``; a failure to start it is logged and
    the daemon serves without it (a viewer is no reason to refuse to fly)."""
    if not config.live.enabled:
        return None
    from onboard.record.live import LiveView, LiveViewError

    try:
        live = LiveView(config.live.host, config.live.port, name=f"onboard {config.vehicle_id}")
    except LiveViewError as error:
        log.error("%s; serving without the live view", error)
        return None
    if not config.live.loopback_only:
        log.warning(
            "the live view on %s is reachable from other machines, without authentication "
            "(live.host = %r)",
            live.url,
            config.live.host,
        )
    return live


def _vehicle(config: Config) -> MavsdkVehicle:
    from onboard.vehicle.link import MavsdkVehicle

    return MavsdkVehicle(
        config.vehicle.connection_url,
        connect_timeout_s=config.vehicle.connect_timeout_s,
        health_timeout_s=config.vehicle.health_timeout_s,
        command_timeout_s=config.vehicle.command_timeout_s,
        takeoff_timeout_s=config.vehicle.takeoff_timeout_s,
    )


def mcap_recorder_factory(
    config: Config,
    loop: asyncio.AbstractEventLoop,
    on_error: Callable[[RecordingError], None] | None = None,
) -> Callable[[str, Mapping[str, Mapping[str, str]]], McapRecorder]:
    """One MCAP file per mission in ``record.directory``, with the mission's metadata; its
    write failures go to ``on_error`` (the daemon's, which says so and may abort)."""
    from onboard.record.writer import McapRecorder, mission_metadata

    def recorder(mission_id: str, metadata: Mapping[str, Mapping[str, str]]) -> McapRecorder:
        records = mission_metadata(mission_id=mission_id, vehicle_id=config.vehicle_id)
        records.update({name: dict(values) for name, values in metadata.items()})
        return McapRecorder(
            config.record.directory,
            mission_id,
            records,
            flush_interval_s=config.record.flush_interval_s,
            chunk_size=config.record.chunk_size,
            on_error=on_error,
            loop=loop,
        )

    return recorder


def build_daemon(
    config: Config,
    vehicle: MavsdkVehicle,
    bus: Bus,
    live: LiveView | None,
    loop: asyncio.AbstractEventLoop,
) -> Daemon:
    """The mission daemon on the real parts; its recordings report their failures to it.

    ``bus`` is the daemon's port, not necessarily Zenoh, so test harnesses build the
    daemon exactly as the service does."""
    from onboard.cameras import load_camera_library
    from onboard.mission.daemon import Daemon

    holder: list[Daemon] = []

    def failed(error: RecordingError) -> None:
        if holder:
            holder[0]._recording_failed(error)

    recorder = mcap_recorder_factory(config, loop, on_error=failed)
    daemon = Daemon(
        config,
        vehicle=vehicle,
        bus=bus,
        recorder_factory=recorder,
        cameras=load_camera_library(),
        live=live,
    )
    holder.append(daemon)
    return daemon


async def serve(config: Config) -> int:
    """Run the service until SIGTERM/SIGINT; 0 when it stopped cleanly."""
    from onboard.comms.server import ZenohBus

    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(signum, stop.set)
    notifier = SystemdNotifier()
    vehicle = _vehicle(config)
    try:
        if await unless_set(stop, _connect(vehicle, notifier, CONNECT_RETRY_S)) is None:
            return 0
        bus = ZenohBus.from_config(config)
        live = _live_view(config)
        try:
            await _serve(config, build_daemon(config, vehicle, bus, live, loop), notifier, stop)
        finally:
            bus.close()
            if live is not None:
                _close_quietly(live)
    finally:
        await _close_vehicle(vehicle)
        notifier.close()
    log.info("onboard daemon stopped")
    return 0


async def _serve(
    config: Config, daemon: Daemon, notifier: SystemdNotifier, stop: asyncio.Event
) -> None:
    """Serve until ``stop`` or a daemon service fails; then end the mission safely."""
    loop = asyncio.get_running_loop()
    daemon.bus.start(loop, daemon.on_survey, daemon.on_command)
    freeze_startup_heap()
    daemon.publish_status("daemon up")
    notifier.ready(f"IDLE: autopilot on {config.vehicle.connection_url}, zenoh up")
    log.info("onboard daemon %s ready", config.vehicle_id)
    services = loop.create_task(
        supervise(daemon.pump_telemetry(), watchdog(daemon, notifier), _vehicle_at_start(daemon))
    )
    try:
        ended = await unless_set(stop, _until_done(services))
        if ended is not None and ended.exception() is not None:
            log.error("a daemon service failed: %r; ending the mission safely", ended.exception())
        notifier.stopping("stopping: ending the mission safely, closing the recording")
        await daemon.shutdown()
    finally:
        await cancel_and_wait((services,))


async def _until_done(services: asyncio.Task[None]) -> None:
    """Wait for the services without taking their cancellation for ours."""
    await asyncio.wait({services})
    error = None if services.cancelled() else services.exception()
    if error is not None:
        raise error


def _close_quietly(live: LiveView) -> None:
    try:
        live.close()
    except Exception:  # the viewer's own failure is no reason to stop closing the rest
        log.exception("live view did not close cleanly")


async def _close_vehicle(vehicle: MavsdkVehicle) -> None:
    try:
        await vehicle.close()
    except Exception:
        log.exception("the vehicle link did not close cleanly")
