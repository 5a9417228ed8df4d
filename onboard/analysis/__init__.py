"""Post-flight analysis: MCAP recording -> metrics, plots, report (``onboard analyze``).

``analyze_to_dir(path, out_dir)`` is the one call the demo needs; ``analyze_recording``
gives the numbers without writing anything.
"""

from onboard.analysis.flight import FlightAnalysis, analyze_flight, analyze_recording
from onboard.analysis.load import FlightData, load_flight
from onboard.analysis.plan import trajectory_from_record
from onboard.analysis.report import Report, analyze_to_dir, summary_lines, write_report

__all__ = [
    "FlightAnalysis",
    "FlightData",
    "Report",
    "analyze_flight",
    "analyze_recording",
    "analyze_to_dir",
    "load_flight",
    "summary_lines",
    "trajectory_from_record",
    "write_report",
]
