"""PX4's own survey against the daemon's, on real PX4 v1.16 SITL: the same viewpoints twice.

(a) ``mission``: as QGroundControl's Survey would fly them in PX4 mission mode, uploaded
    over the MAVLink mission protocol: take-off, DO_CHANGE_SPEED to the camera's v_blur,
    per lane a turnaround waypoint 10 m before it, the lane start with
    DO_SET_CAM_TRIGG_DIST at the viewpoint spacing (TRIG_MODE=4), the lane end, trigger
    distance 0, a turnaround waypoint 10 m past it; then land.
(b) ``daemon``: ``onboard daemon`` flying the same request over Zenoh, PX4 on its MAVSDK
    port, the camera through PX4 (``mavlink-autopilot``, TRIG_MODE=1), as ``onboard demo``.

Each run gets a fresh PX4 (``onboard.testing.px4_sitl``); the same observer, a ground
station on PX4's GCS link (UDP 14550: CAMERA_TRIGGER and LOCAL_POSITION_NED at 50 Hz,
both on PX4's clock), measures both. Viewpoints come from the survey room
(``onboard.tasking``), never re-derived here. One line per run:

    first-to-last picture time, pictures taken, pictures within 1.0 m (horizontal) of a
    viewpoint, the fastest picture against v_blur, and the whole mission (arm to disarm);

then how far PX4's velocity estimate (off which that speed is read) strays from the rate of
its own position, and for the daemon the speed at the pictures flown against predicted (the
scatter ``planner.passage_speed_target`` must leave room for). ``--px4-log`` keeps PX4's
work dir (OUT/px4-<run>) and compares its estimate with the simulator's ground truth at the
pictures (needs pyulog).

Needs ``ONBOARD_PX4_BUILD`` and a private network namespace (PX4 listens on every
interface); run as root it enters one itself (``unshare -n``):

    ONBOARD_PX4_BUILD=.../build/px4_sitl_default .venv/bin/python bench/versus_px4_mission.py
    ... bench/versus_px4_mission.py my_request.json --only daemon
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pymavlink import mavutil

from onboard.cameras import load_camera_library
from onboard.config import load_config
from onboard.mission.request import decode_request, task_for_request
from onboard.survey.coverage import SurveyGrid
from onboard.survey.geo import ned_to_geodetic
from onboard.testing.ports import free_port
from onboard.testing.px4_sitl import (
    Px4Sitl,
    Px4SitlError,
    private_netns_problem,
    px4_build_from_env,
)
from onboard.vehicle.trigger_rules import STOP_SPEED_M_S

REPO = Path(__file__).resolve().parent.parent
DEMO_REQUEST = REPO / "examples" / "survey_demo.json"
GCS_URL = "udpin:127.0.0.1:14550"  # PX4 SITL's GCS link sends here (instance 0)
TURNAROUND_M = 10.0
NEAR_M = 1.0
_REEXEC = "ONBOARD_VERSUS_IN_NETNS"

MAV = mavutil.mavlink


# -- the observer: a ground station on PX4's GCS link ---------------------------------------


@dataclass
class Observed:
    """What the ground station saw; times are PX4's boot clock (s) unless named host."""

    positions: list[tuple[float, float, float, float, float, float, float]] = field(
        default_factory=list
    )  # t, x, y, z, vx, vy, vz
    triggers: list[tuple[float, int]] = field(default_factory=list)  # t, seq
    armed_host_s: float | None = None
    disarmed_host_s: float | None = None
    home: tuple[float, float, float, float, float, float] | None = None  # lat, lon, alt, x, y, z
    status_texts: list[str] = field(default_factory=list)
    armable: bool = False  # SYS_STATUS health: PX4's pre-arm checks pass (what MAVSDK reads)


class GroundStation:
    """pymavlink on the GCS link: records in a thread; protocol replies go to a queue."""

    _PROTOCOL = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "COMMAND_ACK")

    def __init__(self, url: str = GCS_URL) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        self.seen = Observed()
        self.replies: queue.Queue[Any] = queue.Queue()
        self._armed = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="gcs", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        last_heartbeat = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last_heartbeat > 0.5:  # a GCS announces itself, as QGroundControl does
                self.conn.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                last_heartbeat = now
            msg = self.conn.recv_match(blocking=True, timeout=0.1)
            if msg is None or msg.get_srcSystem() != 1:
                continue
            self._record(msg)

    def _record(self, msg: Any) -> None:
        kind = msg.get_type()
        seen = self.seen
        if kind == "LOCAL_POSITION_NED":
            seen.positions.append(
                (msg.time_boot_ms * 1e-3, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
            )
        elif kind == "CAMERA_TRIGGER":
            seen.triggers.append((msg.time_usec * 1e-6, int(msg.seq)))
        elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
            armed = bool(msg.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
            if armed and not self._armed and seen.armed_host_s is None:
                seen.armed_host_s = time.monotonic()
            if not armed and self._armed and seen.armed_host_s is not None:
                seen.disarmed_host_s = time.monotonic()
            self._armed = armed
        elif kind == "HOME_POSITION":
            seen.home = (
                msg.latitude * 1e-7,
                msg.longitude * 1e-7,
                msg.altitude * 1e-3,
                msg.x,
                msg.y,
                msg.z,
            )
        elif kind == "SYS_STATUS":
            seen.armable = bool(
                msg.onboard_control_sensors_health & MAV.MAV_SYS_STATUS_PREARM_CHECK
            )
        elif kind == "STATUSTEXT":
            seen.status_texts.append(str(msg.text))
        elif kind in self._PROTOCOL:
            self.replies.put(msg)

    @property
    def armed(self) -> bool:
        return self._armed

    def reply(self, kinds: Sequence[str], timeout_s: float) -> Any:
        give_up = time.monotonic() + timeout_s
        while (left := give_up - time.monotonic()) > 0:
            try:
                msg = self.replies.get(timeout=left)
            except queue.Empty:
                break
            if msg.get_type() in kinds:
                return msg
        raise TimeoutError(f"no {'/'.join(kinds)} from PX4 within {timeout_s:g} s")

    def command(self, command: int, *params: float, timeout_s: float = 3.0) -> int:
        """COMMAND_LONG, answered by its COMMAND_ACK's result."""
        values = [*params, *([0.0] * (7 - len(params)))]
        self.conn.mav.command_long_send(1, 1, command, 0, *values)
        give_up = time.monotonic() + timeout_s
        while True:
            ack = self.reply(("COMMAND_ACK",), max(0.01, give_up - time.monotonic()))
            if ack.command == command:
                return int(ack.result)

    def start_camera_trigger_stream(self, timeout_s: float = 90.0) -> None:
        """PX4's GCS link (normal mode) does not stream CAMERA_TRIGGER: ask for it, once PX4
        answers (HOME_POSITION seen)."""
        wait_for("HOME_POSITION", lambda: self.seen.home is not None, timeout_s, self)
        interval_us = 1e6 / 100.0  # sent as each picture is taken, up to 100 Hz
        result = self.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 112.0, interval_us)
        if result != MAV.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"PX4 refused to stream CAMERA_TRIGGER (MAV_RESULT {result})")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()


def settle(gcs: GroundStation, settle_s: float) -> None:
    """Wait until PX4 could arm, then ``settle_s`` more on the ground.

    SITL boots, and its estimator reports ready, seconds before a flight; a real aircraft
    sits powered for minutes first. Flown within ~15 s of boot, the first lane drifted: the
    paper flight's ended 1.0-1.1 m across (truth 1.5 m, predicted 0.27; two flights), the
    demo's carried its fastest pictures (7-9, in every flight). 60 s later (one flight each):
    0.27 m, as predicted, and the demo's lane 1 no faster than the others.
    """
    wait_for("PX4 armable", lambda: gcs.seen.armable, 90.0, gcs)
    time.sleep(settle_s)


def wait_for(what: str, condition: Any, timeout_s: float, gcs: GroundStation) -> None:
    give_up = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > give_up:
            tail = "; ".join(gcs.seen.status_texts[-5:])
            raise TimeoutError(f"{what}: not within {timeout_s:g} s (PX4 said: {tail})")
        time.sleep(0.1)


# -- (a) PX4 mission mode, as QGroundControl's Survey ------------------------------------------


@dataclass(frozen=True)
class Item:
    command: int
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    ned: tuple[float, float, float] | None = None  # position items only


def lanes(grid: SurveyGrid) -> list[np.ndarray]:
    """The viewpoints of each lane, in flying order."""
    return [grid.viewpoints[grid.lane_index == i] for i in range(grid.n_lanes)]


def survey_items(grid: SurveyGrid) -> list[Item]:
    """QGroundControl's Survey pattern with turnarounds and distance triggering."""
    assert grid.v_blur is not None, "the request needs a shutter time (v_blur)"
    first = grid.viewpoints[0]
    items = [
        Item(MAV.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, math.nan), (0.0, 0.0, float(first[2]))),
        Item(MAV.MAV_CMD_DO_CHANGE_SPEED, (1.0, float(grid.v_blur), -1.0, 0.0)),
    ]
    waypoint = (0.0, 0.0, 0.0, math.nan)  # no hold, default acceptance, yaw unchanged
    for lane in lanes(grid):
        start, end = lane[0], lane[-1]
        direction = (end - start) / np.linalg.norm(end - start)
        spacing = float(np.mean(np.linalg.norm(np.diff(lane, axis=0), axis=1)))
        before = start - TURNAROUND_M * direction
        past = end + TURNAROUND_M * direction
        items += [
            Item(MAV.MAV_CMD_NAV_WAYPOINT, waypoint, tuple(before)),
            Item(MAV.MAV_CMD_NAV_WAYPOINT, waypoint, tuple(start)),
            # distance, shutter integration (unused), trigger once now
            Item(MAV.MAV_CMD_DO_SET_CAM_TRIGG_DIST, (spacing, 0.0, 1.0, 0.0)),
            Item(MAV.MAV_CMD_NAV_WAYPOINT, waypoint, tuple(end)),
            Item(MAV.MAV_CMD_DO_SET_CAM_TRIGG_DIST, (0.0, 0.0, 0.0, 0.0)),
            Item(MAV.MAV_CMD_NAV_WAYPOINT, waypoint, tuple(past)),
        ]
    last = items[-1].ned
    assert last is not None
    items.append(Item(MAV.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, math.nan), (last[0], last[1], 0.0)))
    return items


def upload_mission(gcs: GroundStation, items: list[Item]) -> None:
    """The MAVLink mission protocol: MISSION_COUNT, one MISSION_ITEM_INT per request, ACK."""
    home = gcs.seen.home
    assert home is not None
    lat0, lon0, alt0, hx, hy, hz = home
    mav = gcs.conn.mav
    mav.mission_count_send(1, 1, len(items), MAV.MAV_MISSION_TYPE_MISSION)
    while True:
        msg = gcs.reply(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), 5.0)
        if msg.get_type() == "MISSION_ACK":
            if msg.type != MAV.MAV_MISSION_ACCEPTED:
                raise RuntimeError(f"PX4 refused the mission (MAV_MISSION_RESULT {msg.type})")
            return
        item = items[msg.seq]
        x = y = 0
        z = 0.0
        frame = MAV.MAV_FRAME_MISSION
        if item.ned is not None:
            relative = np.array([item.ned[0] - hx, item.ned[1] - hy, 0.0])
            lat, lon, _ = ned_to_geodetic(relative, (lat0, lon0, alt0))
            x, y = round(float(lat) * 1e7), round(float(lon) * 1e7)
            z = float(-(item.ned[2] - hz))  # metres above home
            frame = MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        mav.mission_item_int_send(
            1,
            1,
            msg.seq,
            frame,
            item.command,
            0,
            1,
            *item.params,
            x,
            y,
            z,
            MAV.MAV_MISSION_TYPE_MISSION,
        )


def fly_mission(
    build: Path,
    grid: SurveyGrid,
    timeout_s: float,
    px4_workdir: Path | None = None,
    settle_s: float = 0.0,
) -> Observed:
    """``px4_workdir``: PX4's work dir, kept (its ulog) instead of a temporary one;
    ``settle_s``: seconds PX4 sits armable on the ground before the flight (:func:`settle`)."""
    with Px4Sitl(build, params={"TRIG_MODE": 4}, workdir=px4_workdir) as px4:
        gcs = GroundStation()
        try:
            gcs.start_camera_trigger_stream()
            upload_mission(gcs, survey_items(grid))
            settle(gcs, settle_s)
            give_up = time.monotonic() + 90.0
            while gcs.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) != MAV.MAV_RESULT_ACCEPTED:
                if time.monotonic() > give_up:  # the EKF needs a few seconds after boot
                    raise RuntimeError(f"PX4 would not arm: {gcs.seen.status_texts[-3:]}")
                time.sleep(1.0)
            result = gcs.command(MAV.MAV_CMD_MISSION_START, 0.0, 0.0)
            if result != MAV.MAV_RESULT_ACCEPTED:
                raise RuntimeError(f"MISSION_START refused (MAV_RESULT {result})")
            wait_for(
                "mission flown and disarmed",
                lambda: gcs.seen.disarmed_host_s is not None,
                timeout_s,
                gcs,
            )
        except Exception:
            print(px4.log_tail(15), file=sys.stderr)
            raise
        finally:
            gcs.close()
        return gcs.seen


# -- (b) the daemon, as `onboard demo` runs it -------------------------------------------------


def fly_daemon(
    build: Path,
    request_path: Path,
    out: Path,
    timeout_s: float,
    planner: Sequence[str] = (),
    realtime: bool = False,
    px4_workdir: Path | None = None,
    settle_s: float = 0.0,
) -> tuple[Observed, Path | None]:
    """``planner``: ``key = value`` lines (TOML) for the daemon's ``[planner]`` table;
    ``px4_workdir`` and ``settle_s`` as :func:`fly_mission`'s."""
    from onboard.commands.demo import _stop
    from onboard.testing.ground import submit_and_follow, write_daemon_config

    zenoh_port = free_port()
    config_path = write_daemon_config(
        out,
        vehicle_id="versus",
        connection_url="udpin://127.0.0.1:14540",  # PX4's MAVSDK port
        zenoh_port=zenoh_port,
        planner=planner,
    )
    recording: Path | None = None
    with Px4Sitl(build, params={"TRIG_MODE": 1}, workdir=px4_workdir) as px4:
        gcs = GroundStation()
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        daemon = _spawn_daemon(config_path, out / "daemon.log", env, realtime)
        try:
            gcs.start_camera_trigger_stream()
            # a survey that plans in a second reaches preflight before PX4's estimator has
            # settled, and preflight refuses it ("not armable"): submit once PX4 could arm
            settle(gcs, settle_s)
            final = submit_and_follow(
                f"tcp/127.0.0.1:{zenoh_port}",
                "versus",
                json.loads(request_path.read_text()),
                up_within_s=90.0,
                timeout_s=timeout_s,
                daemon_log=out / "daemon.log",
            )
            if final is not None and final.recording:
                recording = Path(final.recording)
            if final is None or final.last_error:
                detail = final.last_error if final is not None else "timed out"
                print(f"daemon mission: {detail}", file=sys.stderr)
            if gcs.seen.armed_host_s is not None:
                wait_for("disarmed", lambda: gcs.seen.disarmed_host_s is not None, 120.0, gcs)
        except Exception:
            print(px4.log_tail(15), file=sys.stderr)
            raise
        finally:
            _stop("daemon", daemon, 60.0)
            gcs.close()
    return gcs.seen, recording


def _spawn_daemon(
    config: Path, log_path: Path, env: dict[str, str], realtime: bool = False
) -> subprocess.Popen[bytes]:
    """``realtime``: the daemon alone under SCHED_RR priority 1 (``chrt -r 1``), so the
    50 Hz stream is not starved on a loaded machine while PX4 keeps its own scheduling."""
    log = log_path.open("wb")
    prefix = ["chrt", "-r", "1"] if realtime else []
    return subprocess.Popen(
        [*prefix, sys.executable, "-m", "onboard.cli", "daemon", "--config", str(config)],
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        env=env,
    )


# -- figures --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Figures:
    pictures: int
    first_to_last_s: float
    within: int  # pictures within NEAR_M (horizontal) of a viewpoint
    viewpoints_covered: int  # viewpoints with a picture within NEAR_M
    worst_m: float  # largest picture-to-nearest-viewpoint distance
    fastest_m_s: float
    mission_s: float


def figures(seen: Observed, viewpoints: np.ndarray) -> Figures:
    pos = np.array(seen.positions, dtype=float).reshape(-1, 7)
    times = np.array([t for t, _ in seen.triggers], dtype=float)
    mission = (
        seen.disarmed_host_s - seen.armed_host_s
        if seen.armed_host_s is not None and seen.disarmed_host_s is not None
        else math.nan
    )
    if times.size == 0 or pos.shape[0] < 2:
        return Figures(0, math.nan, 0, 0, math.nan, math.nan, mission)
    order = np.argsort(pos[:, 0])
    pos = pos[order]
    at = np.column_stack([np.interp(times, pos[:, 0], pos[:, k]) for k in range(1, 7)])
    horizontal = np.linalg.norm(at[:, None, 0:2] - viewpoints[None, :, 0:2], axis=2)
    nearest = horizontal.min(axis=1)
    return Figures(
        pictures=int(times.size),
        first_to_last_s=float(times.max() - times.min()),
        within=int(np.count_nonzero(nearest <= NEAR_M)),
        viewpoints_covered=int(np.count_nonzero(horizontal.min(axis=0) <= NEAR_M)),
        worst_m=float(nearest.max()),
        fastest_m_s=float(np.hypot(at[:, 3], at[:, 4]).max()),
        mission_s=float(mission),
    )


def line(label: str, fig: Figures, n_viewpoints: int, v_blur: float) -> str:
    return (
        f"{label:<22} first-to-last picture {fig.first_to_last_s:6.1f} s  pictures "
        f"{fig.pictures:3d}/{n_viewpoints}  within {NEAR_M:g} m of a viewpoint {fig.within:3d} "
        f"(viewpoints covered {fig.viewpoints_covered}/{n_viewpoints}, worst {fig.worst_m:.2f} m)  "
        f"fastest picture {fig.fastest_m_s:.2f} m/s vs v_blur {v_blur:.2f}  "
        f"mission (arm to disarm) {fig.mission_s:6.1f} s"
    )


#: Window over which the velocity estimate is compared with its own position's rate of change.
ESTIMATE_WINDOW_S = 3.0


def estimate_line(seen: Observed) -> str:
    """How far PX4's velocity estimate strays from the rate of its own position estimate.

    The speed at exposure is read off the estimator's velocity (LOCAL_POSITION_NED vx, vy),
    which no flight model predicts: over a few seconds it can disagree with the position
    estimate's change (which follows GPS) by tenths of a m/s. Each window's mean velocity
    against its position change over the window, horizontal, airborne windows only.
    """
    pos = np.array(seen.positions, dtype=float).reshape(-1, 7)
    pos = pos[np.argsort(pos[:, 0])]
    if pos.shape[0] < 2:
        return "velocity estimate vs position rate: no positions"
    edges = np.arange(pos[0, 0], pos[-1, 0] - ESTIMATE_WINDOW_S, ESTIMATE_WINDOW_S)
    bias: list[float] = []
    for start in edges:
        window = pos[(pos[:, 0] >= start) & (pos[:, 0] <= start + ESTIMATE_WINDOW_S)]
        span = float(window[-1, 0] - window[0, 0]) if len(window) > 10 else 0.0
        if span < 0.8 * ESTIMATE_WINDOW_S or float(-window[:, 3].mean()) < 2.0:  # on the ground
            continue
        mean_velocity = np.trapezoid(window[:, 4:6], window[:, 0], axis=0) / span
        rate = (window[-1, 1:3] - window[0, 1:3]) / span
        bias.append(float(np.linalg.norm(mean_velocity - rate)))
    if not bias:
        return "velocity estimate vs position rate: not airborne"
    return (
        f"velocity estimate vs position rate ({ESTIMATE_WINDOW_S:g} s windows, horizontal): "
        f"RMS {math.sqrt(float(np.mean(np.square(bias)))):.2f} m/s, max {max(bias):.2f} m/s "
        f"({len(bias)} windows)"
    )


def prediction_line(recording: Path) -> str:
    """Flown against predicted speed at the pictures (the daemon's own telemetry at the
    exposure against the plan's flight prediction): the scatter the blur margin must cover.
    Stops count too: the prediction reads them on the pass the camera fires on."""
    from onboard.analysis import analyze_recording

    pictures = [
        (v.speed_m_s, v.predicted_speed_m_s, v.planned_speed_m_s < STOP_SPEED_M_S)
        for v in analyze_recording(recording)[0].viewpoints
        if math.isfinite(v.speed_m_s + v.predicted_speed_m_s)
    ]
    if not pictures:
        return "speed at the pictures, flown - predicted: no prediction recorded"
    flown, predicted, stops = np.array(pictures, dtype=float).T
    residual = flown - predicted
    return (
        f"speed at the pictures, flown - predicted ({len(residual)}, {int(stops.sum())} "
        f"stop(s)): mean "
        f"{residual.mean():+.2f} sd {residual.std():.2f} max {residual.max():+.2f} m/s; "
        f"fastest predicted {predicted.max():.2f}, flown {flown.max():.2f} m/s"
    )


class _PictureLog:
    """PX4's own log of one run (its ulog) read at the pictures it triggered."""

    TOPICS = (
        "vehicle_local_position",
        "vehicle_local_position_groundtruth",
        "vehicle_local_position_setpoint",
        "trajectory_setpoint",
        "camera_trigger",
    )

    def __init__(self, data: dict[str, Any], name: str) -> None:
        self.data, self.name = data, name
        t = data["camera_trigger"]["timestamp"] * 1e-6
        self.t = t[-self.at("vehicle_local_position", "z", t) > 2.0]  # airborne (not seq 0)

    def at(self, topic: str, key: str, t: np.ndarray | None = None) -> np.ndarray:
        when = self.t if t is None else t
        return np.interp(when, self.data[topic]["timestamp"] * 1e-6, self.data[topic][key])

    def xy(self, topic: str, x: str, y: str) -> np.ndarray:
        return np.column_stack([self.at(topic, x), self.at(topic, y)])


def _picture_log(px4_workdir: Path) -> _PictureLog | str:
    logs = sorted(px4_workdir.glob("log/**/*.ulg"), key=lambda p: p.stat().st_mtime)
    if not logs:
        return f"no ulog under {px4_workdir}"
    try:
        from pyulog import ULog  # type: ignore[import-not-found]  # optional, bench only
    except ImportError:
        return f"pip install pyulog to read {logs[-1]}"
    data = {d.name: d.data for d in ULog(str(logs[-1]), list(_PictureLog.TOPICS)).data_list}
    missing = [name for name in _PictureLog.TOPICS if name not in data]
    if missing:
        return f"{logs[-1]} lacks {missing}"
    log = _PictureLog(data, logs[-1].name)
    return log if log.t.size else "no picture in the air"


def truth_line(px4_workdir: Path) -> str:
    """PX4's velocity estimate against the simulator's ground truth at the pictures, from
    the run's ulog (PX4 SITL logs vehicle_local_position_groundtruth): what a real camera
    would have blurred with, beside the figure above (which, like any flight log, is the
    estimate)."""
    log = _picture_log(px4_workdir)
    if isinstance(log, str):
        return f"ground truth: {log}"
    estimate = np.linalg.norm(log.xy("vehicle_local_position", "vx", "vy"), axis=1)
    truth = np.linalg.norm(log.xy("vehicle_local_position_groundtruth", "vx", "vy"), axis=1)
    error = estimate - truth
    spread = " ".join(
        f"{name} {value:+.2f}"
        for name, value in (("mean", error.mean()), ("max", error.max()), ("min", error.min()))
    )
    head = f"ground truth at the {log.t.size} pictures: fastest {truth.max():.2f} m/s"
    return (
        f"{head} (estimate {estimate.max():.2f}); estimate - truth {spread} "
        f"sd {error.std():.2f} m/s ({log.name})"
    )


def _stats(values: np.ndarray) -> str:
    return f"mean {values.mean():+.2f} sd {values.std():.2f} max {values.max():+.2f}"


def scatter_lines(px4_workdir: Path, per_picture: bool = False) -> list[str]:
    """Where the speed at the pictures comes from, along the streamed setpoint's velocity:
    the setpoint's own speed at the exposure, what PX4's position loop made of it (its
    velocity setpoint: feed-forward + MPC_XY_P x the position error), the estimate it
    flew that to, and the ground truth. Lane pictures (streamed within 5 % of the run's
    median speed there) apart from the rest (lane ends and starts, turns)."""
    log = _picture_log(px4_workdir)
    if isinstance(log, str):
        return [f"scatter: {log}"]
    return scatter_from_log(log, per_picture)


def scatter_from_log(log: _PictureLog, per_picture: bool = False) -> list[str]:
    streamed = log.xy("trajectory_setpoint", "velocity[0]", "velocity[1]")
    speed = np.linalg.norm(streamed, axis=1)
    along = streamed / np.maximum(speed, 1e-6)[:, None]

    def component(topic: str, x: str, y: str) -> np.ndarray:
        return np.asarray(np.sum(log.xy(topic, x, y) * along, axis=1))

    pushed = component("vehicle_local_position_setpoint", "vx", "vy") - speed
    estimate = component("vehicle_local_position", "vx", "vy") - speed
    truth = component("vehicle_local_position_groundtruth", "vx", "vy") - speed
    behind = component("trajectory_setpoint", "position[0]", "position[1]") - component(
        "vehicle_local_position", "x", "y"
    )
    lane = np.abs(speed - np.median(speed)) <= 0.05 * np.median(speed)
    lines = [
        f"  lane pictures ({int(lane.sum())}), along the setpoint, m/s over its speed: "
        f"PX4 velocity setpoint {_stats(pushed[lane])}; estimate {_stats(estimate[lane])}; "
        f"truth {_stats(truth[lane])}; setpoint ahead of the estimate {_stats(behind[lane])} m"
    ]
    if (~lane).any():  # the setpoint is in the turn by then: its speed is no yardstick
        fastest = np.linalg.norm(log.xy("vehicle_local_position", "vx", "vy"), axis=1)
        true = np.linalg.norm(log.xy("vehicle_local_position_groundtruth", "vx", "vy"), axis=1)
        lines.append(
            f"  the other {int((~lane).sum())} (lane ends and starts): fastest estimate "
            f"{fastest[~lane].max():.2f}, truth {true[~lane].max():.2f} m/s; setpoint ahead "
            f"of the estimate {_stats(behind[~lane])} m"
        )
    if per_picture:
        lines.append("   #  setpoint  PX4 vsp  estimate  truth  (m/s along)  ahead (m)")
        lines += [
            f"  {i:2d}  {speed[i]:8.2f}  {speed[i] + pushed[i]:7.2f}  {speed[i] + estimate[i]:8.2f}"
            f"  {speed[i] + truth[i]:5.2f}  {behind[i]:+20.2f}"
            for i in range(speed.size)
        ]
    return ["scatter at the pictures (PX4's log):", *lines]


def stream_line(recording: Path) -> str:
    from onboard.analysis import analyze_recording

    stream = analyze_recording(recording)[0].setpoint_stream
    if stream is None:
        return "daemon setpoint stream: not recorded"
    return (
        f"daemon setpoint stream  {stream.rate_hz:.1f} Hz  p99 {stream.p99_interval_s * 1e3:.1f} ms"
        f"  max {stream.max_interval_s * 1e3:.1f} ms  gaps>{stream.gap_threshold_s * 1e3:.0f} ms "
        f"{len(stream.gaps)}  worst lateness {stream.max_late_s * 1e3:.1f} ms"
    )


# -- entry ----------------------------------------------------------------------------------


def _fly_and_report_mission(
    build: Path, grid: SurveyGrid, args: argparse.Namespace, px4_log_out: Path | None
) -> None:
    work = px4_log_out / "px4-mission" if px4_log_out is not None else None
    seen = fly_mission(build, grid, args.timeout, work, args.settle)
    assert grid.v_blur is not None  # main refuses a request without one
    fig = figures(seen, grid.viewpoints)
    print(line("PX4 mission (QGC)", fig, grid.n_viewpoints, grid.v_blur), flush=True)
    print(estimate_line(seen))
    if work is not None:
        print(truth_line(work))


def _fly_and_report_daemon(
    build: Path,
    request_path: Path,
    grid: SurveyGrid,
    args: argparse.Namespace,
    planner: list[str],
    out: Path,
) -> None:
    work = out / "px4-daemon" if args.px4_log else None
    seen, recording = fly_daemon(
        build, request_path, out, args.timeout, planner, args.rt, work, args.settle
    )
    assert grid.v_blur is not None
    fig = figures(seen, grid.viewpoints)
    print(line("onboard daemon", fig, grid.n_viewpoints, grid.v_blur), flush=True)
    print(estimate_line(seen))
    if work is not None:
        print(truth_line(work))
        print("\n".join(scatter_lines(work, args.per_picture)))
    if recording is not None:
        print(stream_line(recording))
        print(prediction_line(recording))
        print(f"daemon recording: {recording}; logs in {out}")


def _enter_netns(argv: list[str]) -> int:
    """Re-run this script inside a private network namespace (root only)."""
    problem = private_netns_problem()
    if problem is None:
        return -1
    if os.geteuid() != 0 or os.environ.get(_REEXEC) or shutil.which("unshare") is None:
        print(
            f"versus_px4_mission: {problem}\n  run it as root (it enters `unshare -n` itself) or "
            "inside `unshare -n sh -c 'ip link set lo up && ...'`",
            file=sys.stderr,
        )
        return 2
    env = {**os.environ, _REEXEC: "1"}
    script = 'ip link set lo up && exec "$@"'
    return subprocess.call(
        ["unshare", "-n", "sh", "-c", script, "sh", sys.executable, __file__, *argv], env=env
    )


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("request", nargs="?", default=str(DEMO_REQUEST), help="SurveyRequest JSON")
    parser.add_argument("--only", choices=("mission", "daemon"), help="fly one of the two only")
    parser.add_argument("--out", help="directory for the daemon's recording and logs")
    parser.add_argument("--timeout", type=float, default=600.0, help="per run, seconds")
    parser.add_argument(
        "--planner",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a [planner] setting for the daemon (TOML value), e.g. passage_speed_target=0.95",
    )
    parser.add_argument(
        "--rt", action="store_true", help="run the daemon under chrt -r 1 (root): clean timing"
    )
    parser.add_argument(
        "--settle",
        type=float,
        default=0.0,
        metavar="S",
        help="seconds PX4 sits armable on the ground before each flight (estimator settling)",
    )
    parser.add_argument(
        "--px4-log",
        action="store_true",
        help="keep PX4's work dir in OUT/px4-<run> and compare its estimate with ground truth",
    )
    parser.add_argument(
        "--per-picture",
        action="store_true",
        help="with --px4-log: each picture's setpoint, PX4 velocity setpoint, estimate, truth",
    )
    args = parser.parse_args(argv)
    try:
        build = px4_build_from_env()
    except Px4SitlError as error:
        print(f"versus_px4_mission: {error}", file=sys.stderr)
        return 2
    if build is None:
        print(
            "versus_px4_mission: set ONBOARD_PX4_BUILD=/path/to/PX4-Autopilot/build/"
            "px4_sitl_default (README: Flying against PX4 SITL)",
            file=sys.stderr,
        )
        return 2
    code = _enter_netns(argv)
    if code >= 0:
        return code

    request_path = Path(args.request).resolve()
    task = task_for_request(
        decode_request(request_path.read_bytes()), load_config(), load_camera_library()
    )
    grid = task.grid
    if grid.v_blur is None:
        parser.error("the request needs a shutter time: v_blur sets the mission's speed")
    out = Path(args.out or tempfile.mkdtemp(prefix="onboard-versus-")).resolve()
    out.mkdir(parents=True, exist_ok=True)
    for run in ("mission", "daemon"):
        if args.px4_log and (out / f"px4-{run}").exists():  # PX4 keeps its parameters there
            parser.error(f"--px4-log: {out / f'px4-{run}'} exists; PX4 needs a fresh work dir")
    print(
        f"{request_path.name}: {grid.n_viewpoints} viewpoints in {grid.n_lanes} lanes at "
        f"{grid.altitude_m:.1f} m, v_blur {grid.v_blur:.2f} m/s; PX4 {build}"
    )
    if args.only in (None, "mission"):
        _fly_and_report_mission(build, grid, args, out if args.px4_log else None)
    if args.only in (None, "daemon"):
        planner = [
            f"{key.strip()} = {value.strip()}"
            for key, _, value in (option.partition("=") for option in args.planner)
        ]
        _fly_and_report_daemon(build, request_path, grid, args, planner, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
