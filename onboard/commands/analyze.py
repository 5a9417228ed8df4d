"""``onboard analyze FLIGHT.mcap [MORE.mcap ...] [--out DIR] [--json]``: the post-flight report.

One file: ``DIR/report.md``, ``DIR/report.json`` and the PNG plots, and a short verdict on
the terminal. Several files: one table row each (and, with ``--out``, a report per file
in ``DIR/<file stem>/``). A truncated file is reported as such, from every complete chunk.

Exit status: 0 when every file held a survey and was reported, 1 when one held no survey,
2 when one could not be read at all.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from onboard.analysis.flight import FlightAnalysis
    from onboard.analysis.load import FlightData
    from onboard.analysis.report import Report

EXIT_NO_SURVEY = 1
EXIT_UNREADABLE = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "recordings",
        nargs="+",
        type=Path,
        metavar="FLIGHT.mcap",
        help="MCAP recording(s) written by the daemon",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="where report.md, report.json and the plots go (one file: "
        "default FLIGHT.report/ beside it; several: one subdirectory each)",
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help="print the report's JSON (several files: a JSON list) instead of text",
    )
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    parser.add_argument(
        "--image-names",
        default=None,
        metavar="PATTERN",
        help="image file names in geotags.csv/geo.txt, e.g. 'DJI_{index:04d}.JPG' "
        "(default IMG_{index:04d}.JPG)",
    )
    parser.add_argument(
        "--first-index", type=int, default=1, help="index of the first picture (default 1)"
    )


@dataclass(frozen=True)
class _Analysed:
    analysis: FlightAnalysis
    report: Report | None
    geotags: str | None
    """The line naming the geotag files written (None: none written)."""
    status: int


def _image_naming(args: argparse.Namespace) -> tuple[str, int] | None:
    """The image-name pattern and first index, checked (None after printing why not)."""
    from onboard.analysis.geotags import DEFAULT_IMAGE_NAMES, GeotagError, check_image_names

    # Callers that build their own Namespace (tests, scripts) get the defaults.
    image_names = getattr(args, "image_names", None) or DEFAULT_IMAGE_NAMES
    first_index = getattr(args, "first_index", 1)
    try:
        check_image_names(image_names)
        if first_index < 0:
            raise GeotagError(f"--first-index: must be >= 0, got {first_index}")
    except GeotagError as error:
        print(f"onboard analyze: {error}", file=sys.stderr)
        return None
    return image_names, first_index


def _out_dir(out: Path | None, path: Path, many: bool) -> Path | None:
    """Where one recording's report goes: beside it for one file, a subdirectory each
    under ``--out`` for several (none without ``--out``)."""
    if out is None and not many:
        return path.with_suffix(".report")
    if out is not None and many:
        return out / path.stem
    return out


def _write_geotags(
    path: Path, analysis: FlightAnalysis, data: FlightData, out: Path, naming: tuple[str, int]
) -> str | None:
    from onboard.analysis.geotags import GeotagError, write_geotags

    try:
        tags = write_geotags(analysis, data, out, *naming)
    except GeotagError as error:
        print(f"onboard analyze: {path}: no geotags: {error}", file=sys.stderr)
        return None
    return f"geotags: {tags.summary}"


def _analyse(
    path: Path, out: Path | None, *, plots: bool, naming: tuple[str, int]
) -> _Analysed | int:
    """One recording analysed (and its report and geotags written to ``out``), or the
    exit status of a file that could not be read."""
    from onboard.analysis.flight import analyze_recording
    from onboard.analysis.report import write_report

    if not path.is_file():
        print(f"onboard analyze: {path}: no such file", file=sys.stderr)
        return EXIT_UNREADABLE
    try:
        analysis, series, data = analyze_recording(path)
    except OSError as error:
        print(f"onboard analyze: {path}: cannot be read ({error})", file=sys.stderr)
        return EXIT_UNREADABLE
    status = 0
    if not analysis.has_survey:
        print(f"onboard analyze: {path}: {analysis.no_survey_reason}", file=sys.stderr)
        status = EXIT_NO_SURVEY
    report = None
    geotags = None
    if out is not None:
        report = write_report(analysis, series, data, out, plots=plots)
        if analysis.has_survey:
            geotags = _write_geotags(path, analysis, data, out, naming)
    return _Analysed(analysis, report, geotags, status)


def _print_summary(done: _Analysed) -> None:
    from onboard.analysis.report import summary_lines

    for line in summary_lines(done.analysis):
        print(line)
    if done.report is not None and done.report.markdown_path is not None:
        print(f"report: {done.report.markdown_path} ({len(done.report.plots)} plots)")
    if done.geotags is not None:
        print(done.geotags)


def run(args: argparse.Namespace) -> int:
    from onboard.analysis.report import format_table, report_json, table_row

    naming = _image_naming(args)
    if naming is None:
        return EXIT_UNREADABLE
    many = len(args.recordings) > 1
    status = 0
    rows: list[list[str]] = []
    documents: list[dict[str, object]] = []
    for path in args.recordings:
        done = _analyse(
            path, _out_dir(args.out, path, many), plots=not args.no_plots, naming=naming
        )
        if isinstance(done, int):
            status = max(status, done)
            continue
        status = max(status, done.status)
        if args.json:
            documents.append(report_json(done.analysis))
        elif many:
            rows.append(table_row(done.analysis))
        else:
            _print_summary(done)
    if args.json:
        print(json.dumps(documents if many else (documents[0] if documents else None), indent=2))
    elif many and rows:
        print(format_table(rows))
    return status
