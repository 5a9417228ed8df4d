"""``report.md`` and ``report.json`` (the same numbers), the one-line comparison row, and
the short summary the demo prints.

JSON has no NaN: a number that could not be computed is ``null`` in the JSON and "n/a" in
the Markdown, so a reader never mistakes a missing figure for a zero.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from onboard.analysis.flight import (
    FlightAnalysis,
    Incidents,
    Series,
    SurveyTimes,
    Tracking,
    ViewpointReport,
    analyze_recording,
)
from onboard.analysis.load import FlightData
from onboard.analysis.metrics import BatteryUse, ErrorStats, StreamHealth

REPORT_VERSION = 2
"""2: per-picture ``fired_by``/``along_m``/``across_m``, totals ``missed``/``fired_by``/
``max_along_m``/``max_across_m``, ``tracking.lag``."""


def to_jsonable(value: Any) -> Any:
    """Dataclasses, tuples, numpy scalars -> plain JSON values; NaN and inf -> None."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def report_json(analysis: FlightAnalysis) -> dict[str, Any]:
    document: dict[str, Any] = to_jsonable(analysis)
    document["report_version"] = REPORT_VERSION
    document["has_survey"] = analysis.has_survey
    return document


# ---- formatting ----------------------------------------------------------------------


def fmt(value: float | None, digits: int = 2, unit: str = "") -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    text = f"{value:.{digits}f}"
    return f"{text} {unit}" if unit else text


def _stats_row(name: str, stats: ErrorStats, unit: str) -> str:
    return (
        f"| {name} | {fmt(stats.rms, 2)} | {fmt(stats.p95, 2)} | {fmt(stats.max, 2)} | "
        f"{fmt(stats.t_max, 1)} | {unit} |"
    )


def _yes(flag: bool) -> str:
    return "yes" if flag else "**no**"


def _verdict(analysis: FlightAnalysis) -> list[str]:
    """The four questions of the issue, answered in one line each."""
    totals = analysis.viewpoint_totals
    times = analysis.times
    tracking = analysis.tracking
    lines: list[str] = []
    if totals is not None:
        shown = ", ".join(map(str, totals.missing[:12])) + (
            ", ..." if len(totals.missing) > 12 else ""
        )
        missing = f" (missing: {shown})" if totals.missing else ""
        lines.append(
            f"Pictures: {totals.triggered}/{totals.viewpoints} triggered, "
            f"{totals.confirmed}/{totals.viewpoints} confirmed by the autopilot"
            f"{missing}."
        )
        survey = analysis.survey
        limit = (
            f"{survey.max_blur_px:g} px" if survey and math.isfinite(survey.max_blur_px) else "?"
        )
        fired = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in totals.fired_by.items() if v)
        lines.append(
            f"Pictures to viewpoints: max {fmt(totals.max_along_m, 2, 'm')} along the lane, "
            f"max {fmt(totals.max_across_m, 2, 'm')} across it; fired by {fired or 'none'}."
        )
        lines.append(
            f"Blur: {totals.blurred} picture(s) above {limit}; worst "
            f"{fmt(totals.max_blur_px, 2, 'px')} at {fmt(totals.max_speed_m_s, 2, 'm/s')} "
            f"(v_blur {fmt(survey.v_blur if survey else None, 2, 'm/s')})."
        )
    if tracking is not None:
        p = tracking.position_vs_setpoint_m
        lines.append(
            f"Tracking: position error vs setpoints RMS {fmt(p.rms, 2, 'm')}, "
            f"p95 {fmt(p.p95, 2, 'm')}, max {fmt(p.max, 2, 'm')} at t = {fmt(p.t_max, 1, 's')}."
        )
        lag = tracking.lag
        lines.append(
            f"Lag: the vehicle trailed its setpoints by {fmt(lag.lag_s, 2, 's')} "
            f"(position error RMS {fmt(lag.rms_m, 2, 'm')} against the setpoints shifted by it, "
            f"{fmt(lag.rms_unshifted_m, 2, 'm')} unshifted)."
        )
    if times is not None:
        lines.append(
            f"Time: planned {fmt(times.planned_s, 1, 's')}, flown {fmt(times.flown_s, 1, 's')} "
            f"(to the end point, missed by {fmt(times.end_point_miss_m, 2, 'm')}); "
            f"whole mission {fmt(times.mission_s, 1, 's')}."
        )
    inc = analysis.incidents
    if inc.aborts or inc.rejections or inc.failsafes:
        lines.append(
            "Incidents: " + "; ".join([*inc.aborts, *inc.rejections, *inc.failsafes]) + "."
        )
    return lines


def _file_lines(analysis: FlightAnalysis) -> list[str]:
    f = analysis.file
    lines = [f"- File: `{f.path}` ({f.size_bytes} bytes, {f.chunks} chunks, {f.messages} messages)"]
    if f.truncated:
        lines.append(
            f"- **Truncated**: usable up to byte {f.usable_bytes} of {f.size_bytes}; "
            f"the recording stops in state {f.last_state or 'unknown'} "
            f"({f.reader_error}). Every complete chunk is used."
        )
    else:
        lines.append("- Complete (footer read): nothing was lost.")
    if f.schema_problems:
        lines.append(
            f"- {f.schema_problems} message(s) break their channel's JSON Schema, e.g. "
            + "; ".join(f.schema_problem_examples)
        )
    else:
        lines.append("- Every JSON message validates against its channel's JSON Schema.")
    if f.undecodable:
        lines.append(
            "- Undecodable messages skipped: "
            + ", ".join(f"{k}: {v}" for k, v in sorted(f.undecodable.items()))
        )
    return lines


def _survey_lines(analysis: FlightAnalysis) -> list[str]:
    survey = analysis.survey
    if survey is None:
        return [f"**{analysis.no_survey_reason}**", ""]
    return [
        "## Verdict",
        "",
        *[f"- {line}" for line in _verdict(analysis)],
        "",
        "## Survey",
        "",
        f"- Mission `{survey.mission_id}`, camera {survey.camera}, {survey.viewpoints} viewpoints "
        f"at {fmt(survey.altitude_m, 1, 'm')}, GSD {fmt(survey.gsd_m * 100, 3, 'cm/px')}",
        f"- v_blur {fmt(survey.v_blur, 2, 'm/s')} for {fmt(survey.max_blur_px, 2, 'px')} with "
        f"exposure {fmt(survey.shutter_s * 1e3, 3, 'ms')} ({survey.shutter_source})",
        f"- Plan: {survey.plan_method}, solved in {fmt(survey.plan_solve_s, 2, 's')}",
        "",
    ]


def _seconds_table(first_column: str, rows: Iterable[tuple[str, float | None]]) -> list[str]:
    """A table of durations: a name, then seconds to the hundredth."""
    header = f"| {first_column} | seconds |" if first_column else "| | seconds |"
    return [
        header,
        "|---|---|",
        *[f"| {name} | {fmt(seconds, 2)} |" for name, seconds in rows],
    ]


def _times_lines(times: SurveyTimes | None) -> list[str]:
    if times is None:
        return []
    rows = {
        "planned (trajectory)": times.planned_s,
        "flown (start to arrival at the end point)": times.flown_s,
        "closest approach to the end point (m)": times.end_point_miss_m,
        "setpoints streamed": times.streamed_s,
        "SURVEY state (with offboard pre-roll)": times.survey_state_s,
        "whole mission (first to last transition)": times.mission_s,
    }
    return ["## Survey time", "", *_seconds_table("", rows.items()), ""]


def _tracking_lines(tracking: Tracking | None) -> list[str]:
    if tracking is None:
        return []
    lag = tracking.lag
    return [
        "## Tracking error",
        "",
        "While the trajectory was streamed; t is seconds since the trajectory started.",
        "",
        "| error | RMS | p95 | max | t of max (s) | unit |",
        "|---|---|---|---|---|---|",
        _stats_row("position vs setpoint", tracking.position_vs_setpoint_m, "m"),
        _stats_row("velocity vs setpoint", tracking.velocity_vs_setpoint_m_s, "m/s"),
        _stats_row("position vs plan", tracking.position_vs_plan_m, "m"),
        _stats_row("velocity vs plan", tracking.velocity_vs_plan_m_s, "m/s"),
        "",
        f"Setpoint-to-vehicle lag, measured on this flight (the time shift that best aligns "
        f"the flown positions with the setpoints): {fmt(lag.lag_s, 2, 's')}; "
        f"position error RMS {fmt(lag.rms_m, 2, 'm')} after the shift, "
        f"{fmt(lag.rms_unshifted_m, 2, 'm')} without ({lag.n} samples).",
        "",
    ]


def _viewpoint_row(v: ViewpointReport) -> str:
    blur = fmt(v.blur_px, 2) + (" **blurred**" if v.blurred else "")
    sent = _yes(v.triggered and v.trigger_ok) + (f" ({v.trigger_error})" if v.trigger_error else "")
    return (
        f"| {v.index} | {fmt(v.planned_time_s, 2)} | {fmt(v.trigger_time_s, 2)} | "
        f"{v.fired_by or 'n/a'} | {sent} | {_yes(v.confirmed)} | {fmt(v.along_m, 2)} | "
        f"{fmt(v.across_m, 2)} | {fmt(v.position_error_m, 2)} | "
        f"{fmt(v.horizontal_error_m, 2)} | {fmt(v.speed_m_s, 2)} | "
        f"{fmt(v.predicted_speed_m_s, 2)} | {fmt(v.v_blur, 2)} | {blur} |"
    )


def _viewpoint_lines(viewpoints: Sequence[ViewpointReport]) -> list[str]:
    if not viewpoints:
        return []
    return [
        "## Viewpoints",
        "",
        "Along: the picture from its viewpoint along the planned velocity (> 0: past it); "
        "across: horizontally across the lane (> 0: right of the direction of travel). "
        "Fired by: `crossing` (the vehicle crossed the viewpoint's plane), "
        "`closest_approach` (a stop), `planned_time` (fallback: planned time + lag), "
        "`missed` (could not fire at the viewpoint; never fired late).",
        "",
        "| # | planned t (s) | trigger t (s) | fired by | sent | confirmed | along (m) | "
        "across (m) | error (m) | horiz. (m) | speed (m/s) | predicted (m/s) | v_blur (m/s) | "
        "blur (px) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        *[_viewpoint_row(v) for v in viewpoints],
        "",
    ]


def _stream_lines(stream: StreamHealth | None, times: SurveyTimes | None) -> list[str]:
    if stream is None:
        return []
    origin = times.trajectory_start_unix_s if times is not None else 0.0
    return [
        "## Setpoint stream",
        "",
        f"- {stream.count} setpoints over {fmt(stream.duration_s, 1, 's')}: "
        f"{fmt(stream.rate_hz, 1, 'Hz')}",
        f"- interval p50 {fmt(stream.p50_interval_s * 1e3, 1, 'ms')}, p99 "
        f"{fmt(stream.p99_interval_s * 1e3, 1, 'ms')}, max {fmt(stream.max_interval_s * 1e3, 1, 'ms')}; "
        f"worst lateness {fmt(stream.max_late_s * 1e3, 1, 'ms')}",
        f"- gaps above {stream.gap_threshold_s * 1e3:.0f} ms: {len(stream.gaps)}",
        *[
            f"  - t = {gap.start - origin:.2f} s: {gap.length_s * 1e3:.1f} ms"
            for gap in stream.gaps[:10]
        ],
        "",
    ]


def _state_lines(analysis: FlightAnalysis) -> list[str]:
    return [
        "## States",
        "",
        "| t (s) | from | to | reason |",
        "|---|---|---|---|",
        *[f"| {fmt(t, 2)} | {a} | {b} | {reason} |" for t, a, b, reason in analysis.states],
        "",
        *_seconds_table("state", analysis.time_in_state_s.items()),
        "",
    ]


def _incident_lines(inc: Incidents) -> list[str]:
    out = ["## Aborts, failsafes, warnings", ""]
    listed = [
        ("abort", inc.aborts),
        ("rejected", inc.rejections),
        ("failsafe", inc.failsafes),
        ("warning", inc.warnings),
    ]
    if not any(items for _, items in listed):
        out.append("- none")
    for name, items in listed:
        out += [f"- {name}: {item}" for item in items]
    if inc.flight_modes:
        out.append(
            "- flight modes: " + " -> ".join(f"{m} ({t:.1f} s)" for t, m in inc.flight_modes)
        )
    out.append("")
    return out


def _battery_lines(b: BatteryUse) -> list[str]:
    return [
        "## Battery",
        "",
        f"- {fmt(b.start_percent, 1, '%')} -> {fmt(b.end_percent, 1, '%')}: used "
        f"{fmt(b.used_percent, 1, '%')} ({fmt(b.start_voltage_v, 2, 'V')} -> "
        f"{fmt(b.end_voltage_v, 2, 'V')})",
        "",
    ]


def _closing_lines(notes: Sequence[str], plots: Sequence[tuple[str, str]]) -> list[str]:
    out: list[str] = []
    if notes:
        out += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    if plots:
        out += ["## Plots", ""]
        out += [f"![{title}]({name})\n" for title, name in plots]
    return out


def markdown(analysis: FlightAnalysis, plots: Sequence[tuple[str, str]] = ()) -> str:
    """The report; ``plots`` are (title, file name) pairs beside it."""
    survey = analysis.survey
    title = (survey.name or survey.mission_id or "survey") if survey else "recording"
    out = [
        f"# Flight report: {title}",
        "",
        *_file_lines(analysis),
        "",
        *_survey_lines(analysis),
        *_times_lines(analysis.times),
        *_tracking_lines(analysis.tracking),
        *_viewpoint_lines(analysis.viewpoints),
        *_stream_lines(analysis.setpoint_stream, analysis.times),
        *_state_lines(analysis),
        *_incident_lines(analysis.incidents),
        *_battery_lines(analysis.battery),
        *_closing_lines(analysis.notes, plots),
    ]
    return "\n".join(out)


# ---- comparison table -------------------------------------------------------------------

TABLE_COLUMNS = (
    "recording",
    "file",
    "viewpoints",
    "triggered",
    "confirmed",
    "blurred",
    "max blur px",
    "along m",
    "across m",
    "planned s",
    "flown s",
    "pos RMS m",
    "pos max m",
    "sp p99 ms",
    "gaps",
    "battery %",
    "result",
)


def table_row(analysis: FlightAnalysis) -> list[str]:
    name = Path(analysis.file.path).name
    state = "complete" if analysis.file.complete else "TRUNCATED"
    if analysis.survey is None:
        return [name, state, *["-"] * (len(TABLE_COLUMNS) - 3), "no survey"]
    t = analysis.viewpoint_totals
    times = analysis.times
    track = analysis.tracking
    stream = analysis.setpoint_stream
    inc = analysis.incidents
    result = "aborted" if inc.aborts else "rejected" if inc.rejections else "ok"
    if result == "ok" and t is not None and (t.missing or t.blurred):
        result = "incomplete" if t.missing else "blurred"
    return [
        name,
        state,
        str(t.viewpoints) if t else "-",
        str(t.triggered) if t else "-",
        str(t.confirmed) if t else "-",
        str(t.blurred) if t else "-",
        fmt(t.max_blur_px if t else None, 2),
        fmt(t.max_along_m if t else None, 2),
        fmt(t.max_across_m if t else None, 2),
        fmt(times.planned_s if times else None, 1),
        fmt(times.flown_s if times else None, 1),
        fmt(track.position_vs_setpoint_m.rms if track else None, 2),
        fmt(track.position_vs_setpoint_m.max if track else None, 2),
        fmt(stream.p99_interval_s * 1e3 if stream else None, 1),
        str(len(stream.gaps)) if stream else "-",
        fmt(analysis.battery.used_percent, 1),
        result,
    ]


def format_table(rows: Sequence[Sequence[str]]) -> str:
    """A plain-text table, columns padded to fit (what a terminal shows)."""
    all_rows = [list(TABLE_COLUMNS), *[list(r) for r in rows]]
    widths = [max(len(r[i]) for r in all_rows) for i in range(len(TABLE_COLUMNS))]
    lines = [
        "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in all_rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


# ---- one call for the CLI and the demo ----------------------------------------------------


@dataclass(frozen=True)
class Report:
    analysis: FlightAnalysis
    markdown_path: Path | None
    json_path: Path | None
    plots: tuple[Path, ...]


def summary_lines(analysis: FlightAnalysis) -> list[str]:
    """A few lines for a terminal (the demo ends with these)."""
    f = analysis.file
    head = f"recording {Path(f.path).name}: {f.messages} messages, {f.chunks} chunks, " + (
        "complete"
        if f.complete
        else f"TRUNCATED at byte {f.usable_bytes} of {f.size_bytes} (state {f.last_state})"
    )
    if analysis.survey is None:
        return [head, analysis.no_survey_reason or "no survey"]
    return [head, *_verdict(analysis)]


def write_report(
    analysis: FlightAnalysis,
    series: Series | None,
    data: FlightData,
    out_dir: str | Path,
    *,
    plots: bool = True,
) -> Report:
    """``out_dir/report.md``, ``out_dir/report.json`` and the PNG plots beside them."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[tuple[str, Path]] = []
    if plots and series is not None:
        from onboard.analysis.plots import write_plots

        written = write_plots(analysis, series, data, out)
    md_path = out / "report.md"
    md_path.write_text(markdown(analysis, [(title, p.name) for title, p in written]))
    json_path = out / "report.json"
    document = report_json(analysis)
    document["plots"] = [p.name for _, p in written]
    json_path.write_text(json.dumps(document, indent=2, allow_nan=False) + "\n")
    return Report(analysis, md_path, json_path, tuple(p for _, p in written))


def analyze_to_dir(path: str | Path, out_dir: str | Path, *, plots: bool = True) -> Report:
    """Read, analyse and write the report of one recording: what ``make demo`` ends with."""
    analysis, series, data = analyze_recording(path)
    return write_report(analysis, series, data, out_dir, plots=plots)
