"""The report's PNG plots (matplotlib, Agg: no display on a drone or a CI runner).

Every plot has a title, axis labels with units and a legend; the top view is drawn as a
map (east to the right, north up, equal scale) because that is how an operator reads it.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Polygon as PolygonPatch

from onboard.analysis.flight import FlightAnalysis, Series
from onboard.analysis.load import FlightData
from onboard.analysis.metrics import SETPOINT_GAP_S

DPI = 110
PLANNED = "tab:blue"
FLOWN = "tab:orange"
SETPOINT = "tab:green"
TRIGGER = "tab:red"
LIMIT = "tab:purple"


def footprint_corners(
    north: float, east: float, yaw_deg: float, width_m: float, height_m: float
) -> np.ndarray:
    """Ground corners (n, e) of a nadir image: its height axis points along the heading."""
    a = math.radians(yaw_deg)
    along = np.array([math.cos(a), math.sin(a)])
    across = np.array([-math.sin(a), math.cos(a)])
    centre = np.array([north, east])
    return np.array(
        [
            centre + sa * height_m / 2 * along + sc * width_m / 2 * across
            for sa, sc in ((1, 1), (1, -1), (-1, -1), (-1, 1))
        ]
    )


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _state_lines(ax: Axes, analysis: FlightAnalysis, t_min: float, t_max: float) -> None:
    """A dotted line per state change; changes closer than 3 % of the span share one line,
    labelled with the state they end in, so the labels never pile up."""
    groups: list[tuple[float, str]] = []
    close = 0.03 * max(t_max - t_min, 1e-9)
    for t, _from, to, _reason in analysis.states:
        if not (math.isfinite(t) and t_min <= t <= t_max):
            continue
        if groups and t - groups[-1][0] < close:
            groups[-1] = (groups[-1][0], to)
        else:
            groups.append((t, to))
    for t, to in groups:
        ax.axvline(t, color="0.6", lw=0.8, ls=":")
        ax.text(
            t,
            0.98,
            f"{to} ",
            transform=ax.get_xaxis_transform(),
            rotation=90,
            va="top",
            ha="right",
            fontsize=7,
            color="0.35",
        )


def plot_top_view(analysis: FlightAnalysis, series: Series, data: FlightData, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(8, 7))
    camera = data.camera
    drew_footprint = False
    for v in analysis.viewpoints:
        if camera is None or v.trigger_position_ned is None or not math.isfinite(v.yaw_deg):
            continue
        n, e, d = v.trigger_position_ned
        altitude = -d
        if not (math.isfinite(altitude) and altitude > 0):
            continue
        width, height = camera.footprint(altitude)
        corners = footprint_corners(n, e, v.yaw_deg, width, height)
        ax.add_patch(
            PolygonPatch(
                corners[:, ::-1],
                closed=True,
                fill=True,
                alpha=0.08,
                fc=TRIGGER,
                ec=TRIGGER,
                lw=0.6,
                label=None if drew_footprint else "image footprint (measured)",
            )
        )
        drew_footprint = True
    if series.plan_position.size:
        ax.plot(
            series.plan_position[:, 1],
            series.plan_position[:, 0],
            color=PLANNED,
            lw=1.6,
            label="planned path",
        )
    pos = series.position
    if pos.size:
        ax.plot(pos[:, 1], pos[:, 0], color=FLOWN, lw=1.2, label="flown path (telemetry)")
    vps = np.array([v.position_ned for v in analysis.viewpoints]) if analysis.viewpoints else None
    if vps is not None and vps.size:
        ax.scatter(
            vps[:, 1],
            vps[:, 0],
            s=60,
            facecolors="none",
            edgecolors=PLANNED,
            lw=1.5,
            zorder=4,
            label="viewpoints",
        )
        every = max(1, math.ceil(len(analysis.viewpoints) / 40))  # labels stay legible
        for v in analysis.viewpoints[::every]:
            ax.annotate(
                str(v.index),
                (v.position_ned[1], v.position_ned[0]),
                textcoords="offset points",
                xytext=(6, 6),
                fontsize=8,
                color=PLANNED,
            )
    trig = np.array(
        [v.trigger_position_ned for v in analysis.viewpoints if v.trigger_position_ned is not None]
    )
    if trig.size:
        ax.scatter(
            trig[:, 1],
            trig[:, 0],
            marker="x",
            s=50,
            color=TRIGGER,
            zorder=5,
            label="camera triggers (measured position)",
        )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    cut = (
        ""
        if analysis.file.complete
        else f"\n(TRUNCATED recording: ends in {analysis.file.last_state})"
    )
    ax.set_title(f"Top view: planned vs flown path, viewpoints, triggers and footprints{cut}")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def plot_speed(analysis: FlightAnalysis, series: Series, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(9, 4.5))
    if series.t_plan.size:
        ax.plot(
            series.t_plan,
            np.linalg.norm(series.plan_velocity, axis=1),
            color=PLANNED,
            lw=1.6,
            label="planned speed",
        )
    if series.t_setpoint.size:
        ax.plot(
            series.t_setpoint,
            np.linalg.norm(series.setpoint_velocity, axis=1),
            color=SETPOINT,
            lw=0.9,
            ls="--",
            label="setpoint speed",
        )
    if series.t_telemetry.size:
        ax.plot(
            series.t_telemetry,
            np.linalg.norm(series.velocity, axis=1),
            color=FLOWN,
            lw=1.2,
            label="measured speed",
        )
    survey = analysis.survey
    if survey is not None and math.isfinite(survey.v_blur):
        ax.axhline(
            survey.v_blur,
            color=LIMIT,
            ls="-.",
            lw=1.2,
            label=f"v_blur = {survey.v_blur:.2f} m/s ({survey.max_blur_px:g} px)",
        )
    fired = [(v.trigger_time_s, v.speed_m_s) for v in analysis.viewpoints if v.triggered]
    if fired:
        t, s = zip(*fired, strict=True)
        ax.scatter(t, s, marker="v", s=45, color=TRIGGER, zorder=5, label="triggers")
    t_end = series.t_plan[-1] if series.t_plan.size else 0.0
    ax.set_xlim(-2.0, t_end + 3.0)
    shown = series.t_telemetry <= t_end + 3.0
    top = float(np.nanmax(np.linalg.norm(series.velocity[shown], axis=1), initial=0.0))
    if survey is not None and math.isfinite(survey.v_blur):
        top = max(top, survey.v_blur)
    ax.set_ylim(0.0, 1.25 * top if top > 0 else 1.0)
    ax.set_xlabel("time since trajectory start (s)")
    ax.set_ylabel("speed (m/s)")
    ax.set_title("Speed vs time, with v_blur and the camera triggers")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def plot_tracking(analysis: FlightAnalysis, series: Series, path: Path) -> Path:
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    top.plot(
        series.t_error, series.position_error_m, color=FLOWN, lw=1.2, label="position vs setpoint"
    )
    top.plot(
        series.t_error,
        series.plan_position_error_m,
        color=PLANNED,
        lw=1.0,
        ls="--",
        label="position vs plan",
    )
    tr = analysis.tracking
    if tr is not None and math.isfinite(tr.position_vs_setpoint_m.max):
        top.scatter(
            [tr.position_vs_setpoint_m.t_max],
            [tr.position_vs_setpoint_m.max],
            color=TRIGGER,
            zorder=5,
            label=f"max {tr.position_vs_setpoint_m.max:.2f} m at "
            f"{tr.position_vs_setpoint_m.t_max:.1f} s",
        )
    top.set_ylabel("position error (m)")
    top.set_title("Tracking error vs time (while the trajectory was streamed)")
    top.grid(True, alpha=0.3)
    top.legend(loc="upper right", fontsize=8)
    bottom.plot(
        series.t_error, series.velocity_error_m_s, color=FLOWN, lw=1.2, label="velocity vs setpoint"
    )
    bottom.plot(
        series.t_error,
        series.plan_velocity_error_m_s,
        color=PLANNED,
        lw=1.0,
        ls="--",
        label="velocity vs plan",
    )
    bottom.set_xlabel("time since trajectory start (s)")
    bottom.set_ylabel("velocity error (m/s)")
    bottom.grid(True, alpha=0.3)
    bottom.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def plot_intervals(analysis: FlightAnalysis, series: Series, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    intervals_ms = series.setpoint_intervals_s * 1e3
    if intervals_ms.size:
        top = max(float(intervals_ms.max()), SETPOINT_GAP_S * 1e3) * 1.05
        ax.hist(
            intervals_ms,
            bins=np.linspace(0.0, top, 60),
            color=SETPOINT,
            alpha=0.8,
            label=f"{intervals_ms.size} intervals",
        )
    stream = analysis.setpoint_stream
    if stream is not None and math.isfinite(stream.p99_interval_s):
        ax.axvline(
            stream.p50_interval_s * 1e3,
            color=PLANNED,
            ls="--",
            lw=1.2,
            label=f"p50 {stream.p50_interval_s * 1e3:.1f} ms",
        )
        ax.axvline(
            stream.p99_interval_s * 1e3,
            color=FLOWN,
            ls="--",
            lw=1.2,
            label=f"p99 {stream.p99_interval_s * 1e3:.1f} ms",
        )
    ax.axvline(
        SETPOINT_GAP_S * 1e3,
        color=TRIGGER,
        lw=1.2,
        label=f"gap threshold {SETPOINT_GAP_S * 1e3:.0f} ms "
        f"({len(stream.gaps) if stream else 0} gaps)",
    )
    ax.set_yscale("log")
    ax.set_xlabel("interval between setpoints (ms)")
    ax.set_ylabel("count (log scale)")
    ax.set_title("Setpoint stream: interval histogram")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def plot_altitude(analysis: FlightAnalysis, series: Series, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(9, 4.5))
    if series.t_telemetry.size:
        ax.plot(
            series.t_telemetry,
            -series.position[:, 2],
            color=FLOWN,
            lw=1.2,
            label="measured altitude",
        )
    if series.t_setpoint.size:
        ax.plot(
            series.t_setpoint,
            -series.setpoint_position[:, 2],
            color=SETPOINT,
            lw=0.9,
            ls="--",
            label="setpoint altitude",
        )
    if series.t_plan.size:
        ax.plot(
            series.t_plan,
            -series.plan_position[:, 2],
            color=PLANNED,
            lw=1.6,
            alpha=0.7,
            label="planned altitude",
        )
    survey = analysis.survey
    if survey is not None and math.isfinite(survey.altitude_m):
        ax.axhline(
            survey.altitude_m,
            color=LIMIT,
            ls="-.",
            lw=1.0,
            label=f"survey altitude {survey.altitude_m:.1f} m",
        )
    if series.t_telemetry.size:
        _state_lines(
            ax, analysis, float(np.nanmin(series.t_telemetry)), float(np.nanmax(series.t_telemetry))
        )
    ax.set_xlabel("time since trajectory start (s)")
    ax.set_ylabel("altitude above home (m)")
    ax.set_title("Altitude profile (whole recording; dotted lines: state changes)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower center", fontsize=8)
    return _save(fig, path)


def write_plots(
    analysis: FlightAnalysis, series: Series, data: FlightData, out: Path
) -> list[tuple[str, Path]]:
    """All five plots into ``out``; returns (title, path) pairs in report order."""
    return [
        ("Top view", plot_top_view(analysis, series, data, out / "top_view.png")),
        ("Speed vs time", plot_speed(analysis, series, out / "speed.png")),
        ("Tracking error", plot_tracking(analysis, series, out / "tracking_error.png")),
        ("Setpoint intervals", plot_intervals(analysis, series, out / "setpoint_intervals.png")),
        ("Altitude profile", plot_altitude(analysis, series, out / "altitude.png")),
    ]
