"""Setpoint streamer benchmark: 50 Hz to the simulated PX4 through real MAVSDK.

Streams for ``--duration`` seconds (default 60) and prints the send period's p50/p99/max,
the gaps above 40 ms, the deadlines skipped, the setpoints the simulator received against
those sent, and this process's CPU use; then the same while the planner solves the
800-viewpoint lawnmower in its worker process (re-solved back to back until the stream
ends). Prints figures and never asserts: a missed target prints ``target ... MISSED``.

    .venv/bin/python bench/streamer.py               # about 2.5 minutes
    .venv/bin/python bench/streamer.py --duration 15
    ONBOARD_PX4_BUILD=... unshare -n sh -c 'ip link set lo up && .venv/bin/python bench/streamer.py --px4'

The simulator runs in its own process so the CPU figure is the daemon side only (event
loop + MAVSDK threads); like the daemon, this process freezes its startup heap out of the
garbage collector's full passes before streaming (with 40 plans of 800 viewpoints arriving
in a run, each full pass over the unfrozen heap held the loop 20-35 ms). Targets: p99 within 2 ms of 20 ms, no gap above 40 ms, 100 %
received, in both runs. "Received" counts distinct setpoints of ours that reached the
simulator; MAVSDK's own 20 Hz re-sends of an unchanged setpoint are not counted.
"Skipped" counts deadlines dropped because the loop (or the link) was held up by more than a
period: those setpoints were never sent, so a hole shows there and in the max interval, not
in the lateness of the setpoints that were sent. "In machine stalls" counts the gaps during
which a second process, doing nothing but sleep 5 ms at a time, also woke more than 15 ms
late: the CPU was taken by other work on the machine, not by this process's code.

``--px4`` streams to real PX4 SITL (``ONBOARD_PX4_BUILD``, inside a private network
namespace) instead; PX4 cannot report what it received, so "received" is not printed.
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import math
import multiprocessing as mp
import os
import socket
import sys
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import contextlib

from onboard.mission.planner import PlanningJob, WorkerError, run_in_worker, run_planning_job
from onboard.service.serve import freeze_startup_heap
from onboard.vehicle.link import MavsdkVehicle, route_mavsdk_logs
from onboard.vehicle.protocol import FlightMode
from onboard.vehicle.streamer import SetpointStreamer, StreamedSetpoint, StreamResult

PERIOD_S = 0.02
P99_TOLERANCE_S = 0.002
GAP_S = 0.040


# -- the simulator, in its own process ----------------------------------------------------


def _sim_process(conn: Connection, mavsdk_port: int) -> None:
    from onboard.sim import SimParams, SimulatedAutopilot

    sim = SimulatedAutopilot(
        SimParams(local_position_after_s=0.5, global_position_after_s=1.0),
        local_port=0,
        target=("127.0.0.1", mavsdk_port),
    ).start()
    conn.send("ready")
    while True:
        command = conn.recv()
        if command == "stop":
            break
        start = int(command)
        log = sim.setpoint_log[start:]
        conn.send((len(sim.setpoint_log), [tuple(r.position) for r in log]))
    sim.stop()
    conn.close()


def _witness_process(conn: Connection) -> None:
    """Sleep 5 ms at a time and note every wake-up more than 10 ms late, until told to stop."""
    stalls: list[tuple[float, float]] = []
    while not conn.poll():
        t = time.monotonic()
        time.sleep(0.005)
        late = time.monotonic() - t - 0.005
        if late > 0.010:
            stalls.append((t, late))
    conn.send(stalls)


class Witness:
    """A second process that only sleeps: when it too wakes late, the machine was stalled
    (CPU shared with other work), not this process's code. ``time.monotonic`` is
    CLOCK_MONOTONIC, the same clock in both processes."""

    def __init__(self) -> None:
        context = mp.get_context("spawn")
        self._conn, child = context.Pipe()
        self._process = context.Process(target=_witness_process, args=(child,), daemon=True)
        self._process.start()

    def stop(self) -> list[tuple[float, float]]:
        self._conn.send("stop")
        stalls: list[tuple[float, float]] = self._conn.recv() if self._conn.poll(10.0) else []
        self._process.join(timeout=5.0)
        return stalls


def gaps_in_machine_stalls(
    send_times: list[float], stalls: list[tuple[float, float]], gap_s: float = GAP_S
) -> tuple[int, int]:
    """(gaps above ``gap_s``, of which the witness was also stalled inside the gap)."""
    gaps = [(a, b) for a, b in itertools.pairwise(send_times) if b - a > gap_s]
    shared = sum(
        1 for a, b in gaps if any(a <= t + late and t <= b and late > 0.015 for t, late in stalls)
    )
    return len(gaps), shared


class SimProcess:
    def __init__(self, port: int) -> None:
        context = mp.get_context("spawn")
        self._conn, child = context.Pipe()
        self._process = context.Process(target=_sim_process, args=(child, port), daemon=True)
        self._process.start()
        if not self._conn.poll(30.0) or self._conn.recv() != "ready":
            raise RuntimeError("simulator process did not start")

    def setpoints_since(self, index: int) -> tuple[int, list[tuple[float, ...]]]:
        self._conn.send(str(index))
        return self._conn.recv()  # type: ignore[no-any-return]

    def stop(self) -> None:
        self._conn.send("stop")
        self._process.join(timeout=10.0)
        if self._process.is_alive():
            self._process.kill()


# -- what is streamed ---------------------------------------------------------------------


@dataclass(frozen=True)
class _Sample:
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    acceleration: tuple[float, float, float]


@dataclass(frozen=True)
class Circle:
    """A slow circle from the hover point (every setpoint differs, so each is countable)."""

    start: tuple[float, float, float]
    duration: float
    radius: float = 8.0
    speed: float = 1.5
    ramp_s: float = 3.0

    def sample(self, t: float) -> _Sample:
        t = min(max(t, 0.0), self.duration)
        a = self.speed / self.ramp_s
        if t < self.ramp_s:
            s, v, at = 0.5 * a * t * t, a * t, a
        else:
            s, v, at = self.speed * (t - 0.5 * self.ramp_s), self.speed, 0.0
        theta = math.pi + s / self.radius
        cx, cy = self.start[0] + self.radius, self.start[1]
        c, si = math.cos(theta), math.sin(theta)
        tangent = (-si, c)
        normal = (-c, -si)  # towards the centre
        ac = v * v / self.radius
        return _Sample(
            (cx + self.radius * c, cy + self.radius * si, self.start[2]),
            (v * tangent[0], v * tangent[1], 0.0),
            (at * tangent[0] + ac * normal[0], at * tangent[1] + ac * normal[1], 0.0),
        )


def lawnmower_800() -> list[list[float]]:
    """20 lanes x 40 viewpoints, 25 m apart, at 60 m: the 800-viewpoint case."""
    points: list[list[float]] = []
    for lane in range(20):
        east = [25.0 * j for j in range(40)]
        if lane % 2:
            east.reverse()
        points += [[30.0 * lane + 20.0, e, -60.0] for e in east]
    return points


# -- one run ------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunFigures:
    label: str
    result: StreamResult
    received: int | None  # None: the autopilot cannot tell (PX4)
    sent: int
    gaps_in_machine_stalls: int
    cpu_percent: float
    wall_s: float
    note: str


async def stream_once(
    vehicle: MavsdkVehicle, sim: SimProcess | None, duration: float, label: str, load: bool
) -> RunFigures:
    records: list[StreamedSetpoint] = []
    streamer = SetpointStreamer(vehicle, on_setpoint=records.append)
    start_index = sim.setpoints_since(10**9)[0] if sim is not None else 0
    stop_load = asyncio.Event()
    solves: list[float] = []

    async def planner_load() -> None:
        job = PlanningJob(
            waypoints_ned=lawnmower_800(),
            start_position_ned=[0.0, 0.0, -60.0],
            u_max=14.0,
            v_max=10.0,
            v_max_up=3.0,
            v_max_down=1.5,
            v_blur=5.0,
            switching_points=3,
            min_thrust_up=0.0,
            time_limit_s=120.0,
        )
        while not stop_load.is_set():
            started = time.monotonic()
            try:
                await run_in_worker(run_planning_job, job, time_limit_s=150.0)
            except WorkerError as error:
                print(f"  planner worker: {error.kind}: {error}")
                return
            solves.append(time.monotonic() - started)

    trajectory = Circle(vehicle.telemetry.position_ned, duration)
    loader = asyncio.create_task(planner_load()) if load else None
    witness = Witness()
    cpu0, wall0 = time.process_time(), time.monotonic()
    result = await streamer.run(trajectory)
    cpu1, wall1 = time.process_time(), time.monotonic()
    _, shared = gaps_in_machine_stalls([r.sent_monotonic_s for r in records], witness.stop())
    stop_load.set()
    if loader is not None:
        loader.cancel()  # cancelling kills the worker process
        with contextlib.suppress(asyncio.CancelledError):
            await loader
    await asyncio.sleep(0.5)  # the last datagrams
    # MAVLink carries float32: compare our setpoints as they went on the wire.
    ours = {tuple(float(np.float32(c)) for c in r.position) for r in records}
    received: int | None = None
    if sim is not None:
        _, received_positions = sim.setpoints_since(start_index)
        received = len(ours & set(received_positions))
    note = ""
    if load:
        note = f"planner: {len(solves)} solve(s) of 800 viewpoints finished during the run" + (
            f", {min(solves):.1f}-{max(solves):.1f} s each" if solves else " (one in flight)"
        )
    return RunFigures(
        label=label,
        result=result,
        received=received,
        sent=len(ours),
        gaps_in_machine_stalls=shared,
        cpu_percent=100.0 * (cpu1 - cpu0) / (wall1 - wall0),
        wall_s=wall1 - wall0,
        note=note,
    )


def report(figures: RunFigures, misses: list[str]) -> None:
    stats = figures.result.stats
    received = (
        f"received {figures.received}/{figures.sent} distinct "
        f"({100.0 * figures.received / max(figures.sent, 1):.2f} %)  "
        if figures.received is not None
        else ""
    )
    print(
        f"{figures.label:<22} sent {stats.sent:5d}  p50 {stats.p50_s * 1e3:6.2f} ms  "
        f"p99 {stats.p99_s * 1e3:6.2f} ms  max {stats.max_s * 1e3:6.2f} ms  "
        f"gaps>40ms {stats.gaps:3d} ({figures.gaps_in_machine_stalls} in machine stalls)  skipped {stats.missed_deadlines:3d} "
        f"(longest run {stats.longest_skip})  late max {stats.max_lateness_s * 1e3:5.2f} ms  "
        f"{received}CPU {figures.cpu_percent:5.1f} % of a core  [{figures.result.reason.value}]"
    )
    if figures.note:
        print(f"  {figures.note}")
    if abs(stats.p99_s - PERIOD_S) > P99_TOLERANCE_S:
        misses.append(f"{figures.label}: p99 {stats.p99_s * 1e3:.2f} ms not within 2 ms of 20 ms")
    long_gaps = stats.max_s > GAP_S
    if long_gaps:
        misses.append(f"{figures.label}: a gap of {stats.max_s * 1e3:.1f} ms above 40 ms")
    if stats.missed_deadlines:
        misses.append(f"{figures.label}: {stats.missed_deadlines} deadlines skipped")
    if figures.received is not None and figures.received != figures.sent:
        misses.append(f"{figures.label}: received {figures.received} of {figures.sent}")


async def px4_main_async(duration: float) -> int:
    """The same two runs against real PX4 SITL (see the module docstring)."""
    from onboard.testing.px4_sitl import Px4Sitl, Px4SitlError, px4_build_from_env

    try:
        build = px4_build_from_env()
        if build is None:
            raise Px4SitlError("--px4 needs ONBOARD_PX4_BUILD=.../build/px4_sitl_default")
        px4 = Px4Sitl(build).start()
    except Px4SitlError as error:
        print(f"streamer bench: {error}", file=sys.stderr)
        return 2
    route_mavsdk_logs()
    misses: list[str] = []
    vehicle = MavsdkVehicle(px4.mavsdk_url, connect_timeout_s=30.0, health_timeout_s=90.0)
    try:
        await vehicle.connect()
        await vehicle.wait_healthy()
        await vehicle.arm()
        await vehicle.takeoff(5.0)
        freeze_startup_heap()  # as the daemon does once it is up (onboard.service.serve)
        print(f"streaming {duration:g} s at 50 Hz to PX4 SITL (cores: {os.cpu_count()})")
        report(await stream_once(vehicle, None, duration, "PX4 idle", load=False), misses)
        # PX4 reports the mode at 1 Hz: wait for the HOLD that ended the first run to show.
        give_up = time.monotonic() + 5.0
        while vehicle.telemetry.flight_mode == FlightMode.OFFBOARD and time.monotonic() < give_up:
            await asyncio.sleep(0.1)
        report(
            await stream_once(vehicle, None, duration, "PX4 planner solving 800", load=True), misses
        )
    finally:
        await vehicle.close()
        px4.stop()
    for miss in misses:
        print(f"target {miss} MISSED")
    return 0


# -- "live view connected": the Foxglove live view serving a client while we stream --------


def _foxglove_client_process(conn: Connection, url: str, n_channels: int) -> None:
    """A Foxglove WebSocket client in its own process (the ground station's laptop):
    subscribes to every channel and drains messages until told to stop. Niced, since on a
    drone it runs on another machine: the row measures the daemon's side (the tee on the
    loop, the SDK's server threads), not a viewer sharing the companion computer's cores."""
    import json as _json

    os.nice(10)

    import websockets.sync.client as ws_client

    with ws_client.connect(url, subprotocols=["foxglove.sdk.v1"]) as ws:  # type: ignore[list-item]
        channels: dict[int, str] = {}
        while len(channels) < n_channels:
            message = _json.loads(ws.recv())
            if message["op"] == "advertise":
                channels.update({c["id"]: c["topic"] for c in message["channels"]})
        subscriptions = [{"id": i, "channelId": c} for i, c in enumerate(channels, start=1)]
        ws.send(_json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
        conn.send("subscribed")
        received, size = 0, 0
        while not conn.poll():
            try:
                frame = ws.recv(timeout=0.1)
            except TimeoutError:
                continue
            if isinstance(frame, bytes):
                received, size = received + 1, size + len(frame)
        conn.send((received, size))


async def live_view_row(
    vehicle: MavsdkVehicle, sim: SimProcess, duration: float, *, connected: bool = True
) -> list[str]:
    """Stream as the daemon does with ``[live] enabled``: every setpoint, position (``/pose``
    with attitude) and attitude is teed to the live view on the event loop, as
    ``Daemon._record`` does; with a Foxglove client subscribed to every channel (in its own
    process: the ground station's laptop) or, for the baseline, none. One row: period and
    lateness (send time after its deadline) p99/max, gaps, received."""
    from onboard.comms.messages import AttitudeRecord, PositionVelocityNedRecord
    from onboard.mission.records import setpoint_record
    from onboard.record import foxglove
    from onboard.record.channels import CHANNELS
    from onboard.record.live import LiveView

    label = "live view connected" if connected else "live view, no client"
    live = LiveView("127.0.0.1", 0, name="bench")
    conn, client = None, None
    if connected:
        context = mp.get_context("spawn")
        conn, child = context.Pipe()
        client = context.Process(
            target=_foxglove_client_process, args=(child, live.url, len(CHANNELS)), daemon=True
        )
        client.start()
    misses: list[str] = []
    try:
        if conn is not None:
            if await asyncio.to_thread(conn.recv) != "subscribed":
                raise RuntimeError("the Foxglove client did not subscribe")
            while not live.write("/log", foxglove.log(time.time_ns(), "info", "bench")):
                await asyncio.sleep(0.05)  # the subscription reached the server
        records: list[StreamedSetpoint] = []

        def on_setpoint(record: StreamedSetpoint) -> None:
            records.append(record)
            live.write("/setpoint", setpoint_record(record))

        async def telemetry() -> None:
            async for snap in vehicle.positions():
                live.write(
                    "/telemetry/position_velocity_ned",
                    PositionVelocityNedRecord(
                        time=time.time(),
                        position_ned=snap.position_ned,
                        velocity_ned=snap.velocity_ned,
                    ),
                )
                pose = foxglove.pose(
                    time.time_ns(),
                    snap.position_ned,
                    foxglove.quaternion_from_euler_deg(*snap.attitude_euler_deg),
                )
                if pose is not None:
                    live.write("/pose", pose)

        async def attitudes() -> None:
            async for roll, pitch, yaw in vehicle.attitudes():
                live.write(
                    "/telemetry/attitude",
                    AttitudeRecord(time=time.time(), roll_deg=roll, pitch_deg=pitch, yaw_deg=yaw),
                )

        pumps = [asyncio.create_task(telemetry()), asyncio.create_task(attitudes())]
        for _ in range(100):  # a loaded machine can starve the simulator for a moment
            if time.monotonic() - vehicle.telemetry.last_telemetry_s < 0.1:
                break
            await asyncio.sleep(0.05)
        start_index, _ = sim.setpoints_since(10**9)
        streamer = SetpointStreamer(vehicle, on_setpoint=on_setpoint)
        cpu0, wall0 = time.process_time(), time.monotonic()
        result = await streamer.run(Circle(vehicle.telemetry.position_ned, duration))
        cpu = 100.0 * (time.process_time() - cpu0) / (time.monotonic() - wall0)
        for pump in pumps:
            pump.cancel()
        await asyncio.gather(*pumps, return_exceptions=True)
        await asyncio.sleep(0.5)
        delivered, size = 0, 0
        if conn is not None:
            conn.send("stop")
            delivered, size = await asyncio.to_thread(conn.recv)
        _, received_positions = sim.setpoints_since(start_index)
        ours = {tuple(float(np.float32(c)) for c in r.position) for r in records}
        received = len(ours & set(received_positions))
        late = sorted(r.sent_monotonic_s - r.deadline_s for r in records)
        late_p99 = late[min(len(late) - 1, int(0.99 * len(late)))] if late else math.nan
        stats = result.stats
        print(
            f"{label:<22} sent {stats.sent:5d}  p50 {stats.p50_s * 1e3:6.2f} ms  "
            f"p99 {stats.p99_s * 1e3:6.2f} ms  max {stats.max_s * 1e3:6.2f} ms  "
            f"late p99 {late_p99 * 1e3:5.2f} ms max {late[-1] * 1e3 if late else math.nan:5.2f} ms  "
            f"gaps>40ms {stats.gaps:3d}  received {received}/{len(ours)} distinct  "
            f"CPU {cpu:5.1f} % of a core  [{result.reason.value}]"
        )
        if connected:
            print(
                f"  Foxglove client got {delivered} messages ({size / 1e3:.0f} kB), "
                f"the live view sent {live.sent}"
            )
        if late_p99 > P99_TOLERANCE_S:
            misses.append(f"{label}: late p99 {late_p99 * 1e3:.2f} ms above 2 ms")
        if received != len(ours):
            misses.append(f"{label}: received {received} of {len(ours)}")
    finally:
        live.close()
        if client is not None:
            client.join(timeout=5.0)
            if client.is_alive():
                client.kill()
    return misses


async def main_async(duration: float, live_only: bool = False) -> int:
    route_mavsdk_logs()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    vehicle = MavsdkVehicle(f"udpin://127.0.0.1:{port}", connect_timeout_s=15.0)
    sim = SimProcess(port)
    misses: list[str] = []
    try:
        await vehicle.connect()
        await vehicle.wait_healthy()
        await vehicle.arm()
        await vehicle.takeoff(5.0)
        freeze_startup_heap()  # as the daemon does once it is up (onboard.service.serve)
        print(f"streaming {duration:g} s at 50 Hz to the simulator (cores: {os.cpu_count()})")
        quiet = await stream_once(vehicle, sim, duration, "idle", load=False)
        report(quiet, misses)
        if not live_only:
            loaded = await stream_once(vehicle, sim, duration, "planner solving 800", load=True)
            report(loaded, misses)
        misses += await live_view_row(vehicle, sim, duration, connected=False)
        misses += await live_view_row(vehicle, sim, duration, connected=True)
    finally:
        await vehicle.close()
        sim.stop()
    for miss in misses:
        print(f"target {miss} MISSED")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per run")
    parser.add_argument("--px4", action="store_true", help="stream to PX4 SITL, not the sim")
    parser.add_argument("--live-only", action="store_true", help="the idle and live-view rows only")
    args = parser.parse_args(argv)
    if not (math.isfinite(args.duration) and args.duration >= 5.0):
        parser.error("--duration must be >= 5 s")
    if args.px4:
        return asyncio.run(px4_main_async(args.duration))
    return asyncio.run(main_async(args.duration, args.live_only))


if __name__ == "__main__":
    sys.exit(main())
