"""``onboard grid FILE``: what a survey request will photograph, before flying it.

FILE is a SurveyRequest JSON, a QGroundControl ``.plan``, a KML/KMZ or a GeoJSON area
(``onboard.intake``); options complete or override it. Prints what was taken from the
file and what was ignored, then the derived altitude, GSD, footprint, spacings, sweep
angle, v_blur and the ordered viewpoints, exactly as the daemon would compute them (same
``tasking`` code, same config). Bad input exits 2 with one line on stderr naming the field.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from onboard.commands._files import plot_path_problem, read_input

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.patches import Polygon as PolygonPatch

    from onboard.comms.messages import SurveyRequest
    from onboard.config import Config
    from onboard.intake import LoadedRequest
    from onboard.survey.camera import Camera
    from onboard.survey.coverage import SurveyGrid
    from onboard.tasking import SurveyTask

EXIT_BAD_INPUT = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from onboard.intake import add_override_arguments

    parser.add_argument(
        "request",
        type=Path,
        help="SurveyRequest JSON, QGroundControl .plan, KML/KMZ or GeoJSON file ('-': stdin)",
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        help="config TOML merged over onboard/resources/onboard.toml",
    )
    parser.add_argument(
        "--cameras",
        type=Path,
        default=None,
        help="camera library TOML (default: onboard/resources/cameras.toml)",
    )
    parser.add_argument(
        "--home",
        default=None,
        metavar="LAT,LON,ALT",
        help="vehicle home for a WGS-84 area (default: the request's home)",
    )
    parser.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="OUT.png",
        help="draw the area, footprints and flying order",
    )
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object instead of the table"
    )
    add_override_arguments(parser)


def _parse_home(text: str) -> tuple[float, float, float]:
    """LAT,LON,ALT, checked here under the option's name (the decoder would call a bad one
    ``home_lla``, its name for the vehicle's home, which no user typed)."""
    from onboard.mission.request import RequestError
    from onboard.survey.errors import SurveyError
    from onboard.survey.geo import check_home

    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise RequestError("invalid", "home", f"--home must be LAT,LON,ALT, got {text!r}") from None
    try:
        return check_home((lat, lon, alt), "--home")
    except SurveyError as error:
        raise RequestError("invalid", error.field, error.message) from None


def _fraction_text(seconds: float | None) -> str:
    if seconds is None:
        return "unknown"
    return f"1/{1.0 / seconds:.0f} s" if seconds < 1.0 else f"{seconds:g} s"


def _summary(task: SurveyTask) -> dict[str, Any]:
    grid, camera, limits = task.grid, task.camera, task.limits
    return {
        "camera": camera.name,
        "altitude_m": grid.altitude_m,
        "gsd_m": grid.gsd_m,
        "footprint_m": {
            "width": grid.footprint_m[0],
            "height": grid.footprint_m[1],
            "across": grid.footprint_across_m,
            "along": grid.footprint_along_m,
        },
        "overlap_front": grid.overlap_front,
        "overlap_side": grid.overlap_side,
        "lane_spacing_m": grid.lane_spacing_m,
        "trigger_spacing_m": grid.trigger_spacing_m,
        "sweep_angle_deg": grid.sweep_angle_deg,
        "camera_yaw_deg": grid.camera_yaw_deg,
        "landscape": grid.landscape,
        "shutter_s": grid.shutter_s,
        "max_blur_px": grid.max_blur_px,
        "v_blur": grid.v_blur,
        "u_max": limits.u_max,
        "v_max": limits.v_max,
        "area_m2": grid.area.area,
        "n_lanes": grid.n_lanes,
        "n_viewpoints": grid.n_viewpoints,
        "home": list(task.home) if task.home is not None else None,
        "viewpoints": [
            {"lane": int(lane), "n": float(p[0]), "e": float(p[1]), "d": float(p[2])}
            for p, lane in zip(grid.viewpoints, grid.lane_index, strict=True)
        ],
    }


def _quiet_print(text: str) -> None:
    """Print, but let ``onboard grid ... | head`` end quietly: the reader has what it wanted."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - no traceback at interpreter exit


def _table(task: SurveyTask, name: str | None) -> str:
    grid, camera, limits = task.grid, task.camera, task.limits
    v_blur = (
        (
            f"{grid.v_blur:.2f} m/s ({grid.max_blur_px:g} px blur at "
            f"{_fraction_text(grid.shutter_s)})"
        )
        if grid.v_blur is not None
        else ("none (no shutter time known)")
    )
    lines = [
        f"survey:          {name or '(unnamed)'}",
        f"camera:          {camera.describe()}",
        f"altitude:        {grid.altitude_m:.2f} m above take-off",
        f"GSD:             {grid.gsd_m * 100:.3f} cm/px",
        f"footprint:       {grid.footprint_across_m:.2f} m across x {grid.footprint_along_m:.2f} m "
        f"along the lane ({'landscape' if grid.landscape else 'portrait'})",
        f"lane spacing:    {grid.lane_spacing_m:.2f} m (side overlap {grid.overlap_side:.0%})",
        f"trigger spacing: {grid.trigger_spacing_m:.2f} m at most (front overlap "
        f"{grid.overlap_front:.0%})",
        f"sweep angle:     {grid.sweep_angle_deg:.2f} deg (lane heading from north); "
        f"camera yaw {grid.camera_yaw_deg:.2f} deg",
        f"v_blur:          {v_blur}",
        f"limits:          u_max {limits.u_max:g} N/kg, v_max {limits.v_max:g} m/s",
        f"area:            {grid.area.area:.1f} m^2",
        f"lanes:           {grid.n_lanes}",
        f"viewpoints:      {grid.n_viewpoints}",
        "",
        f"{'#':>5} {'lane':>4} {'north_m':>10} {'east_m':>10} {'down_m':>8}",
    ]
    lines += [
        f"{i:>5} {int(lane):>4} {p[0]:>10.2f} {p[1]:>10.2f} {p[2]:>8.2f}"
        for i, (p, lane) in enumerate(zip(grid.viewpoints, grid.lane_index, strict=True))
    ]
    return "\n".join(lines)


def _patch(ring: Iterable[Sequence[float]], **style: Any) -> PolygonPatch:
    """A (north, east) ring as a map patch (east right, north up)."""
    from matplotlib.patches import Polygon as PolygonPatch

    return PolygonPatch([(p[1], p[0]) for p in ring], closed=True, **style)


def _add_patches(
    ax: Axes, rings: Iterable[Iterable[Sequence[float]]], label: str, **style: Any
) -> None:
    """One patch per ring, only the first labelled: one legend entry for all of them."""
    for k, ring in enumerate(rings):
        ax.add_patch(_patch(ring, label=label if k == 0 else None, **style))


def _draw_area(ax: Axes, grid: SurveyGrid) -> None:
    green = "#2c7a1f"
    area = grid.area
    _add_patches(
        ax,
        [area.exterior.coords],
        "survey area",
        facecolor="#cde8c6",
        edgecolor=green,
        linewidth=2.0,
    )
    holes = (hole.coords for hole in area.interiors)
    _add_patches(
        ax, holes, "hole", facecolor="white", edgecolor=green, linewidth=1.5, hatch="//", zorder=2
    )
    alpha = 0.6 if grid.n_viewpoints <= 60 else 0.25  # many footprints: keep the area visible
    footprints = (footprint.exterior.coords for footprint in grid.footprint_polygons())
    _add_patches(
        ax,
        footprints,
        "image footprint",
        fill=False,
        edgecolor="#3b6fb6",
        alpha=alpha,
        linewidth=0.6,
        zorder=3,
    )


def _mark(ax: Axes, east: float, north: float, marker: str, color: str, label: str) -> None:
    ax.plot(
        east,
        north,
        marker=marker,
        markersize=10,
        markerfacecolor="none",
        markeredgecolor=color,
        markeredgewidth=2,
        linestyle="none",
        label=label,
        zorder=6,
    )


def _draw_order(ax: Axes, grid: SurveyGrid) -> None:
    vp = grid.viewpoints
    ax.plot(vp[:, 1], vp[:, 0], "-", color="#d95f02", linewidth=1.2, label="flying order", zorder=4)
    ax.scatter(
        vp[:, 1],
        vp[:, 0],
        c=range(len(vp)),
        cmap="viridis",
        s=14,
        zorder=5,
        label="viewpoints (colour: order)",
    )
    _mark(ax, vp[0, 1], vp[0, 0], "o", "green", "first")
    _mark(ax, vp[-1, 1], vp[-1, 0], "s", "red", "last")
    ax.plot(
        0.0, 0.0, marker="^", markersize=10, color="black", linestyle="none", label="home", zorder=6
    )


def plot_grid(grid: SurveyGrid, path: Path, title: str) -> None:
    """Map view (east right, north up): area, every footprint, the flying order."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 8), dpi=110)
    _draw_area(ax, grid)
    _draw_order(ax, grid)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.grid(True, linewidth=0.3)
    ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _load(
    args: argparse.Namespace, data: bytes, cameras: Mapping[str, Camera]
) -> LoadedRequest | None:
    """The file as a request (intake), or None after printing why not (exit 2)."""
    from onboard.cameras import load_camera_aliases
    from onboard.config import ConfigError
    from onboard.intake import AreaFileError, load_request, overrides_from_args

    try:
        overrides = overrides_from_args(args)
        aliases = load_camera_aliases(args.cameras)
        return load_request(
            data,
            cameras,
            aliases,
            overrides,
            name=None if str(args.request) == "-" else args.request.name,
        )
    except AreaFileError as error:
        where = error.where if error.where.startswith("--") else f"{args.request}: {error.where}"
        print(f"{where}: {error.message}", file=sys.stderr)
        return None
    except ConfigError as error:
        print(f"config: {error}", file=sys.stderr)
        return None


def _preview_home(loaded: LoadedRequest) -> tuple[tuple[float, float, float] | None, str | None]:
    """Where a previewed WGS-84 area file is drawn about when no home was given: QGC's
    planned home, else the area's first vertex (the drone itself uses its real home)."""
    if loaded.is_request_json or loaded.area.request.get("home") is not None:
        return None, None
    if loaded.area.home is not None:
        lat, lon, _alt = loaded.area.home
        return loaded.area.home, f"home: the plan's plannedHomePosition {lat:.7f}, {lon:.7f}"
    lat, lon = loaded.area.request["area"][0]
    return (lat, lon, 0.0), (
        f"home: the area's first vertex {lat:.7f}, {lon:.7f} (give --home; the drone uses its own)"
    )


def _read(args: argparse.Namespace) -> bytes | None:
    try:
        return read_input(args.request)
    except OSError as error:
        print(f"request: cannot read {args.request}: {error.strerror}", file=sys.stderr)
        return None


def _admit(
    args: argparse.Namespace, loaded: LoadedRequest, config: Config, cameras: Mapping[str, Camera]
) -> tuple[SurveyRequest, SurveyTask] | None:
    """The daemon's own decoder on what would be sent, or None after printing why not."""
    from onboard.mission.request import RequestError, admit_request

    try:
        home = _parse_home(args.home) if args.home is not None else None
        if home is None:
            home, note = _preview_home(loaded)
            if note is not None:
                loaded.area.took.append(note)
        return admit_request(loaded.payload, config, cameras, home)
    except RequestError as error:
        where = "" if loaded.is_request_json else f"{args.request}: "
        print(f"{where}{error.field or 'request'}: {error.message}", file=sys.stderr)
        return None


def _report(
    args: argparse.Namespace, loaded: LoadedRequest, task: SurveyTask, name: str | None
) -> None:
    from onboard.intake import report_lines

    from_file = not loaded.is_request_json or bool(loaded.area.took)
    if args.json:
        summary = _summary(task)
        if from_file:
            summary["source"] = {
                "file": str(args.request),
                "format": loaded.area.format,
                "took": loaded.area.took,
                "ignored": loaded.area.ignored,
            }
        _quiet_print(json.dumps(summary, indent=2))
        return
    if from_file:
        _quiet_print("\n".join([*report_lines(loaded.area, str(args.request)), ""]))
    _quiet_print(_table(task, name))


def _plot(args: argparse.Namespace, grid: SurveyGrid, name: str | None) -> int:
    lanes = f"{grid.n_lanes} lane{'s' if grid.n_lanes != 1 else ''}"
    title = (
        f"{name or args.request.name}: {grid.n_viewpoints} viewpoints, {lanes}\n"
        f"GSD {grid.gsd_m * 100:.2f} cm/px at {grid.altitude_m:.1f} m, overlap "
        f"{grid.overlap_front:.0%} front / {grid.overlap_side:.0%} side, "
        f"sweep {grid.sweep_angle_deg:.1f} deg"
    )
    try:
        plot_grid(grid, args.plot, title)
    except OSError as error:
        print(f"plot: cannot write {args.plot}: {error.strerror}", file=sys.stderr)
        return 1
    if not args.json:
        _quiet_print(f"\nplot written to {args.plot}")
    return 0


def run(args: argparse.Namespace) -> int:
    from onboard.cameras import load_camera_library
    from onboard.config import ConfigError, load_config

    if args.plot is not None and (problem := plot_path_problem(args.plot)) is not None:
        print(problem, file=sys.stderr)
        return EXIT_BAD_INPUT
    data = _read(args)
    if data is None:
        return EXIT_BAD_INPUT
    try:
        config = load_config(args.config)
        cameras = load_camera_library(args.cameras)
    except ConfigError as error:
        print(f"config: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    loaded = _load(args, data, cameras)
    admitted = None if loaded is None else _admit(args, loaded, config, cameras)
    if loaded is None or admitted is None:
        return EXIT_BAD_INPUT
    request, task = admitted
    _report(args, loaded, task, request.name)
    return 0 if args.plot is None else _plot(args, task.grid, request.name)
