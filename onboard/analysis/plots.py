"""The report's PNG plots (matplotlib, Agg: no display on a drone or a CI runner).

Every plot has a title, axis labels with units and a legend; the top view is drawn as a
map (east to the right, north up, equal scale) because that is how an operator reads it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Polygon as PolygonPatch

from onboard.analysis.flight import FlightAnalysis, Series, ViewpointReport
from onboard.analysis.load import FlightData
from onboard.analysis.metrics import SETPOINT_GAP_S, FloatArray
from onboard.survey.camera import Camera

DPI = 110
PLANNED = "tab:blue"
FLOWN = "tab:orange"
SETPOINT = "tab:green"
TRIGGER = "tab:red"
LIMIT = "tab:purple"
TIME_AXIS = "time since trajectory start (s)"
PLAN_LINE: dict[str, Any] = {"color": PLANNED, "lw": 1.6}
SETPOINT_LINE: dict[str, Any] = {"color": SETPOINT, "lw": 0.9, "ls": "--"}
FLOWN_LINE: dict[str, Any] = {"color": FLOWN, "lw": 1.2}
"""One look per source, in every plot: the plan, the setpoints sent, the flight measured."""
LegendPlace = Literal["best", "upper right", "lower center"]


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


def _plot(ax: Axes, t: FloatArray, y: FloatArray, **style: Any) -> None:
    """One line, drawn only where there is something to draw (an aborted flight lacks some)."""
    if t.size:
        ax.plot(t, y, **style)


def _finish(
    ax: Axes,
    *,
    ylabel: str,
    legend: LegendPlace,
    xlabel: str | None = TIME_AXIS,
    title: str | None = None,
) -> None:
    """The labels, grid and legend every plot has."""
    if xlabel is not None:
        ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title is not None:
        ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc=legend, fontsize=8)


def _footprints(ax: Axes, analysis: FlightAnalysis, camera: Camera | None) -> None:
    """Each picture's ground footprint where it was taken (measured position and yaw)."""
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


def _viewpoint_marks(ax: Axes, viewpoints: list[ViewpointReport]) -> None:
    """Viewpoints as circles, numbered (every one up to 40, then evenly thinned)."""
    if not viewpoints:
        return
    vps = np.array([v.position_ned for v in viewpoints])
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
    every = max(1, math.ceil(len(viewpoints) / 40))  # labels stay legible
    for v in viewpoints[::every]:
        ax.annotate(
            str(v.index),
            (v.position_ned[1], v.position_ned[0]),
            textcoords="offset points",
            xytext=(6, 6),
            fontsize=8,
            color=PLANNED,
        )


def _trigger_marks(ax: Axes, viewpoints: list[ViewpointReport]) -> None:
    trig = np.array(
        [v.trigger_position_ned for v in viewpoints if v.trigger_position_ned is not None]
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


def plot_top_view(analysis: FlightAnalysis, series: Series, data: FlightData, path: Path) -> Path:
    """A map: east to the right, north up, equal scale."""
    fig, ax = plt.subplots(figsize=(8, 7))
    _footprints(ax, analysis, data.camera)
    plan, pos = series.plan_position, series.position
    _plot(ax, plan[:, 1], plan[:, 0], label="planned path", **PLAN_LINE)
    _plot(ax, pos[:, 1], pos[:, 0], label="flown path (telemetry)", **FLOWN_LINE)
    _viewpoint_marks(ax, analysis.viewpoints)
    _trigger_marks(ax, analysis.viewpoints)
    ax.set_aspect("equal", adjustable="datalim")
    cut = (
        ""
        if analysis.file.complete
        else f"\n(TRUNCATED recording: ends in {analysis.file.last_state})"
    )
    _finish(
        ax,
        xlabel="east (m)",
        ylabel="north (m)",
        title=f"Top view: planned vs flown path, viewpoints, triggers and footprints{cut}",
        legend="best",
    )
    return _save(fig, path)


def _speed(vectors: FloatArray) -> FloatArray:
    return np.asarray(np.linalg.norm(vectors, axis=1), dtype=float)


def plot_speed(analysis: FlightAnalysis, series: Series, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(9, 4.5))
    _plot(ax, series.t_plan, _speed(series.plan_velocity), label="planned speed", **PLAN_LINE)
    t_sp, v_sp = series.t_setpoint, _speed(series.setpoint_velocity)
    _plot(ax, t_sp, v_sp, label="setpoint speed", **SETPOINT_LINE)
    _plot(ax, series.t_telemetry, _speed(series.velocity), label="measured speed", **FLOWN_LINE)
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
    top = float(np.nanmax(_speed(series.velocity[shown]), initial=0.0))
    if survey is not None and math.isfinite(survey.v_blur):
        top = max(top, survey.v_blur)
    ax.set_ylim(0.0, 1.25 * top if top > 0 else 1.0)
    _finish(
        ax,
        ylabel="speed (m/s)",
        title="Speed vs time, with v_blur and the camera triggers",
        legend="upper right",
    )
    return _save(fig, path)


def _error_lines(
    ax: Axes, t: FloatArray, vs_setpoint: FloatArray, vs_plan: FloatArray, what: str
) -> None:
    """An error against the setpoints (solid) and against the plan (dashed)."""
    ax.plot(t, vs_setpoint, label=f"{what} vs setpoint", **FLOWN_LINE)
    ax.plot(t, vs_plan, color=PLANNED, lw=1.0, ls="--", label=f"{what} vs plan")


def plot_tracking(analysis: FlightAnalysis, series: Series, path: Path) -> Path:
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    _error_lines(
        top, series.t_error, series.position_error_m, series.plan_position_error_m, "position"
    )
    tr = analysis.tracking
    if tr is not None and math.isfinite(tr.position_vs_setpoint_m.max):
        worst = tr.position_vs_setpoint_m
        top.scatter(
            [worst.t_max],
            [worst.max],
            color=TRIGGER,
            zorder=5,
            label=f"max {worst.max:.2f} m at {worst.t_max:.1f} s",
        )
    _finish(
        top,
        xlabel=None,
        ylabel="position error (m)",
        title="Tracking error vs time (while the trajectory was streamed)",
        legend="upper right",
    )
    _error_lines(
        bottom,
        series.t_error,
        series.velocity_error_m_s,
        series.plan_velocity_error_m_s,
        "velocity",
    )
    _finish(bottom, ylabel="velocity error (m/s)", legend="upper right")
    return _save(fig, path)


def plot_intervals(analysis: FlightAnalysis, series: Series, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    intervals_ms = series.setpoint_intervals_s * 1e3
    if intervals_ms.size:
        top = max(float(intervals_ms.max()), SETPOINT_GAP_S * 1e3) * 1.05
        ax.hist(
            intervals_ms,
            bins=np.linspace(0.0, top, 60).tolist(),
            color=SETPOINT,
            alpha=0.8,
            label=f"{intervals_ms.size} intervals",
        )
    stream = analysis.setpoint_stream
    if stream is not None and math.isfinite(stream.p99_interval_s):
        for name, interval_s, color in (
            ("p50", stream.p50_interval_s, PLANNED),
            ("p99", stream.p99_interval_s, FLOWN),
        ):
            ms = interval_s * 1e3
            ax.axvline(ms, color=color, ls="--", lw=1.2, label=f"{name} {ms:.1f} ms")
    ax.axvline(
        SETPOINT_GAP_S * 1e3,
        color=TRIGGER,
        lw=1.2,
        label=f"gap threshold {SETPOINT_GAP_S * 1e3:.0f} ms "
        f"({len(stream.gaps) if stream else 0} gaps)",
    )
    ax.set_yscale("log")
    _finish(
        ax,
        xlabel="interval between setpoints (ms)",
        ylabel="count (log scale)",
        title="Setpoint stream: interval histogram",
        legend="upper right",
    )
    return _save(fig, path)


def plot_altitude(analysis: FlightAnalysis, series: Series, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(9, 4.5))
    up = -series.position[:, 2]
    _plot(ax, series.t_telemetry, up, label="measured altitude", **FLOWN_LINE)
    up_sp = -series.setpoint_position[:, 2]
    _plot(ax, series.t_setpoint, up_sp, label="setpoint altitude", **SETPOINT_LINE)
    up_plan = -series.plan_position[:, 2]
    _plot(ax, series.t_plan, up_plan, label="planned altitude", alpha=0.7, **PLAN_LINE)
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
        t = series.t_telemetry
        _state_lines(ax, analysis, float(np.nanmin(t)), float(np.nanmax(t)))
    _finish(
        ax,
        ylabel="altitude above home (m)",
        title="Altitude profile (whole recording; dotted lines: state changes)",
        legend="lower center",
    )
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
