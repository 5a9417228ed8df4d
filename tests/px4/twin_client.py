"""The one twin client: flies the twin manoeuvres through the project's own vehicle link and
setpoint streamer against any MAVLink endpoint (PX4 SITL or ``onboard sim``).

Run as a script against an endpoint to print the figures as JSON lines:
``python tests/px4/twin_client.py udpin://0.0.0.0:14540 [NAME ...]``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from onboard.sim.manoeuvres import Manoeuvre, Vec3, tracking_figures, twin_manoeuvres
from onboard.vehicle.link import MavsdkVehicle
from onboard.vehicle.streamer import SetpointStreamer, StopReason

ALTITUDE_M = 10.0


@dataclass(frozen=True)
class TwinFlight:
    name: str
    figures: dict[str, float]
    samples: list[tuple[float, Vec3]]
    stop_reason: str
    speed_factor: float  # autopilot clock / wall clock over the flight (PX4 lockstep)


async def _record(vehicle: MavsdkVehicle, out: list[tuple[float, Vec3]]) -> None:
    async for snap in vehicle.positions():
        out.append((snap.position_time_s, snap.position_ned))


async def _record_clock(vehicle: MavsdkVehicle, out: list[tuple[float, float]]) -> None:
    async for msg in vehicle.mavlink_messages("LOCAL_POSITION_NED"):
        out.append((msg.time_s, float(msg.fields["time_boot_ms"]) / 1000.0))


def speed_factor(clock: list[tuple[float, float]]) -> float:
    """How fast the autopilot's clock ran against ours. PX4 SITL runs SIH in lockstep:
    on a loaded machine its time runs slow, so a wall-clock setpoint stream is, in
    PX4's time, a faster manoeuvre than the one planned."""
    if len(clock) < 10:
        return float("nan")
    (w0, b0), (w1, b1) = clock[0], clock[-1]
    return (b1 - b0) / (w1 - w0) if w1 > w0 else float("nan")


async def fly_manoeuvre(vehicle: MavsdkVehicle, manoeuvre: Manoeuvre) -> TwinFlight:
    """Fly ``manoeuvre`` from where the vehicle hovers; HOLD afterwards (the streamer's)."""
    here = vehicle.telemetry.position_ned
    m = manoeuvre.at_origin(here)
    raw: list[tuple[float, Vec3]] = []
    clock: list[tuple[float, float]] = []
    recorders = [
        asyncio.create_task(_record(vehicle, raw)),
        asyncio.create_task(_record_clock(vehicle, clock)),
    ]
    try:
        streamer = SetpointStreamer(vehicle)
        result = await streamer.run(m)
    finally:
        for task in recorders:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
    if result.reason != StopReason.COMPLETED or streamer.tracking_origin_s is None:
        raise RuntimeError(f"{m.name}: stream stopped: {result.reason.value} {result.detail}")
    origin = streamer.tracking_origin_s
    samples = [(t - origin, p) for t, p in raw]
    figures = tracking_figures(m, samples)
    return TwinFlight(m.name, figures, samples, result.reason.value, speed_factor(clock))


async def fly_all(
    url: str, names: Sequence[str] | None = None, settle_s: float = 3.0, attempts: int = 2
) -> list[TwinFlight]:
    """Connect, take off to 10 m, fly the chosen manoeuvres one after the other, land.

    A manoeuvre whose stream stopped early (e.g. telemetry starved on a loaded machine)
    is flown again, up to ``attempts`` times; one that never completes is left out and
    its last error kept in ``FAILURES`` for the caller to report.
    """
    chosen = [m for m in twin_manoeuvres() if not names or m.name in names]
    flights: list[TwinFlight] = []
    FAILURES.clear()
    async with MavsdkVehicle(url, health_timeout_s=90.0) as vehicle:
        await vehicle.wait_healthy()
        await vehicle.arm()
        await vehicle.takeoff(ALTITUDE_M)
        for m in chosen:
            for _ in range(attempts):
                await asyncio.sleep(settle_s)
                try:
                    flights.append(await fly_manoeuvre(vehicle, m))
                    FAILURES.pop(m.name, None)
                    break
                except RuntimeError as error:
                    FAILURES[m.name] = str(error)
                    await _back_to_hold(vehicle)
        await vehicle.land(wait=False)
    return flights


async def _back_to_hold(vehicle: MavsdkVehicle) -> None:
    with contextlib.suppress(Exception):
        await vehicle.hold()
    await asyncio.sleep(5.0)


FAILURES: dict[str, str] = {}


@contextlib.contextmanager
def realtime_scheduling(priority: int = 1) -> Iterator[bool]:
    """Run the flights under SCHED_RR (root only; else unchanged, yields False).

    Both twins keep real time on a wall clock that other work on the machine shares:
    PX4 SITL's lockstep slows its clock, the simulator's physics thread catches up in
    bursts, the daemon's 50 Hz stream skips. Measured here on the demo survey at load 8-10
    on 2 cores: the setpoint jumped 0.5 m in PX4's climb, which at the climb speed of
    MPC_Z_VEL_MAX_UP is never made up (one run aborted on 0.41 s without telemetry), and
    the simulator trailed its climb by up to 1.4 m (0.05-0.2 m under SCHED_RR). Threads
    and processes started inside (PX4, the simulator's thread, the daemon) inherit it.
    """
    policy = getattr(os, "SCHED_RR", None)
    try:
        if policy is None:
            raise PermissionError("no SCHED_RR here")
        before = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except (PermissionError, OSError):
        yield False
        return
    try:
        yield True
    finally:
        os.sched_setscheduler(0, before[0], before[1])


def main(argv: Sequence[str]) -> int:
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    t0 = time.monotonic()
    flights = asyncio.run(fly_all(argv[0], argv[1:] or None))
    for f in flights:
        figures = {k: round(v, 3) for k, v in f.figures.items()}
        print(json.dumps({"name": f.name, **figures, "speed_factor": round(f.speed_factor, 4)}))
    dump = os.environ.get("TWIN_DUMP")
    if dump:
        with open(dump, "w") as fh:
            json.dump({f.name: f.samples for f in flights}, fh)
    print(json.dumps({"wall_s": round(time.monotonic() - t0, 1)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))


# -- the demo survey, flown by the daemon --------------------------------------------------

DEMO_REQUEST = Path(__file__).resolve().parents[2] / "examples" / "survey_demo.json"
DEMO_FIGURES = (
    "rms_m",
    "p95_m",
    "max_m",
    "picture_max_h_m",
    "picture_mean_h_m",
    "flown_time_s",
    "pictures",
)


def fly_demo(mavlink_url: str, out: Path, timeout_s: float = 400.0) -> Path:
    """Run ``onboard daemon`` on ``mavlink_url``, submit the demo survey over Zenoh as a
    ground station would, wait for the mission to end; the recording's path."""
    from onboard.commands.demo import _spawn, _stop
    from onboard.testing.ground import submit_and_follow, write_daemon_config
    from onboard.testing.ports import free_port

    zenoh_port = free_port()
    config = write_daemon_config(
        out, vehicle_id="twin", connection_url=mavlink_url, zenoh_port=zenoh_port
    )
    daemon = _spawn(
        "onboard daemon",
        [sys.executable, "-m", "onboard.cli", "daemon", "--config", str(config)],
        out / "daemon.log",
    )
    try:
        final = submit_and_follow(
            f"tcp/127.0.0.1:{zenoh_port}",
            "twin",
            json.loads(DEMO_REQUEST.read_text()),
            up_within_s=120.0,
            timeout_s=timeout_s,
            daemon_log=out / "daemon.log",
        )
    finally:
        _stop("daemon", daemon, 60.0)
    if final is None or not final.recording:
        raise RuntimeError(f"the demo survey did not finish; see {out / 'daemon.log'}")
    if final.last_error:
        raise RuntimeError(f"the demo survey ended on an error: {final.last_error}")
    return Path(final.recording)


def demo_figures(recording: Path) -> dict[str, float]:
    """``onboard analyze``'s figures of a demo flight: tracking (position vs setpoint),
    picture-to-viewpoint distance (horizontal), flown time and pictures taken."""
    from onboard.analysis import analyze_recording

    analysis = analyze_recording(recording)[0]
    if analysis.tracking is None or analysis.times is None:
        raise RuntimeError(f"{recording}: no tracking in the recording ({analysis.notes})")
    p = analysis.tracking.position_vs_setpoint_m
    taken = [v.horizontal_error_m for v in analysis.viewpoints if v.triggered]
    return {
        "rms_m": p.rms,
        "p95_m": p.p95,
        "max_m": p.max,
        "picture_max_h_m": max(taken) if taken else math.nan,
        "picture_mean_h_m": sum(taken) / len(taken) if taken else math.nan,
        "flown_time_s": analysis.times.flown_s,
        "pictures": float(len(taken)),
    }
