"""``onboard daemon --config FILE``: the service that runs on the drone."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import logging
import signal
import sys
from typing import TYPE_CHECKING

from onboard.config import Config, ConfigError, load_config

if TYPE_CHECKING:
    from onboard.record.live import LiveView

log = logging.getLogger("onboard.daemon")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="TOML file merged over config/onboard.toml")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=args.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        config = load_config(args.config)
        from onboard.comms.zenoh_config import access_control_extra

        access_control_extra(config.zenoh, config.vehicle_id)  # secrets checked before flying
    except ConfigError as error:
        print(f"onboard daemon: {error}", file=sys.stderr)
        return 2
    return asyncio.run(serve(config))


async def _connect(vehicle: object, notifier: object, retry_s: float = 2.0) -> None:
    """Keep trying until the autopilot answers: on the drone it may boot after us."""
    from onboard.vehicle.protocol import VehicleError

    while True:
        try:
            await vehicle.connect()  # type: ignore[attr-defined]
            return
        except VehicleError as error:
            log.warning("autopilot not reachable yet: %s", error)
            notifier.status(f"waiting for the autopilot: {error}")  # type: ignore[attr-defined]
            await asyncio.sleep(retry_s)


def _freeze_startup_heap() -> None:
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


async def _vehicle_at_start(daemon: object, settle_s: float = 2.0) -> None:
    """Say so when the daemon (re)starts with the vehicle armed or flying, then idle.

    After a crash mid-survey PX4's offboard-loss failsafe has the vehicle (POSCTL, descending
    without RC). A restarted daemon knows nothing of that mission, so it commands nothing:
    taking the vehicle back would fight the failsafe or a pilot. It reports the situation on
    ``status`` and ``events``, and preflight refuses every survey until the vehicle has landed
    and disarmed. ``settle_s`` lets HEARTBEAT and EXTENDED_SYS_STATE (armed, in air) arrive.
    """
    await asyncio.sleep(settle_s)
    try:
        snap = daemon.vehicle.telemetry  # type: ignore[attr-defined]
        if snap.armed or snap.in_air:
            where = "in the air" if snap.in_air else "armed on the ground"
            message = (
                f"vehicle is {where} in {snap.flight_mode.value} at daemon start: left to PX4 "
                "and the pilot (nothing commanded); surveys are refused until it has landed "
                "and disarmed"
            )
            daemon.event("warning", message)  # type: ignore[attr-defined]
            daemon.publish_status(message)  # type: ignore[attr-defined]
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
            "(live.host = %r)", live.url, config.live.host,
        )
    return live


async def serve(config: Config) -> int:
    from onboard.cameras import load_camera_library
    from onboard.comms.server import ZenohBus
    from onboard.daemon import Daemon
    from onboard.notify import SystemdNotifier
    from onboard.record.writer import McapRecorder, mission_metadata
    from onboard.supervise import supervise
    from onboard.vehicle.link import MavsdkVehicle

    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(signum, stop.set)
    notifier = SystemdNotifier()
    cameras = load_camera_library()
    vehicle = MavsdkVehicle(
        config.vehicle.connection_url,
        connect_timeout_s=config.vehicle.connect_timeout_s,
        health_timeout_s=config.vehicle.health_timeout_s,
        command_timeout_s=config.vehicle.command_timeout_s,
        takeoff_timeout_s=config.vehicle.takeoff_timeout_s,
    )
    connecting = asyncio.ensure_future(_connect(vehicle, notifier))
    stopping = asyncio.ensure_future(stop.wait())
    await asyncio.wait({connecting, stopping}, return_when=asyncio.FIRST_COMPLETED)
    if stop.is_set():
        connecting.cancel()
        await vehicle.close()
        return 0
    stopping.cancel()

    daemon: Daemon | None = None

    def recorder(mission_id: str, metadata: dict) -> McapRecorder:
        records = mission_metadata(mission_id=mission_id, vehicle_id=config.vehicle_id,
                                   extra=None)
        records.update(metadata)
        return McapRecorder(
            config.record.directory, mission_id, records,
            flush_interval_s=config.record.flush_interval_s, chunk_size=config.record.chunk_size,
            on_error=lambda error: daemon._recording_failed(error) if daemon else None,
            loop=loop,
        )

    bus = ZenohBus.from_config(config)
    live = _live_view(config)
    daemon = Daemon(config, vehicle=vehicle, bus=bus, recorder_factory=recorder, cameras=cameras,
                    live=live)
    bus.start(loop, daemon.on_survey, daemon.on_command)
    _freeze_startup_heap()
    daemon.publish_status("daemon up")
    notifier.ready(f"IDLE: autopilot on {config.vehicle.connection_url}, zenoh up")
    log.info("onboard daemon %s ready", config.vehicle_id)
    services = asyncio.ensure_future(
        supervise(daemon.pump_telemetry(), daemon.watchdog(notifier), _vehicle_at_start(daemon))
    )
    stopping = asyncio.ensure_future(stop.wait())
    try:
        await asyncio.wait({services, stopping}, return_when=asyncio.FIRST_COMPLETED)
        if services.done() and services.exception() is not None:
            log.error("a daemon service failed: %r; ending the mission safely", services.exception())
        notifier.stopping("stopping: ending the mission safely, closing the recording")
        await daemon.shutdown()
    finally:
        services.cancel()
        stopping.cancel()
        with contextlib.suppress(BaseException):
            await services
        bus.close()
        if live is not None:
            with contextlib.suppress(Exception):
                live.close()
        with contextlib.suppress(Exception):
            await vehicle.close()
        notifier.close()
    log.info("onboard daemon stopped")
    return 0
