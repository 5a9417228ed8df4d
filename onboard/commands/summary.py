"""The demo's one-screen summary of a mission recording (``onboard analyze`` goes further)."""

from __future__ import annotations

import math
from pathlib import Path

from onboard.comms.messages import PlanRecord, StateTransition, TriggerRecord, ViewpointsRecord
from onboard.record.reader import read_recording


def summary_lines(path: Path) -> list[str]:
    recording = read_recording(path)
    lines = [f"recording {path.name}: {len(recording.messages)} messages in "
             f"{recording.chunks} chunks{'' if recording.complete else ' (TRUNCATED)'}"]
    plans = [m.decode_as(PlanRecord) for m in recording.topic("/survey/plan")]
    viewpoints = [m.decode_as(ViewpointsRecord) for m in recording.topic("/survey/viewpoints")]
    triggers = [m.decode_as(TriggerRecord) for m in recording.topic("/camera/trigger")]
    states = [m.decode_as(StateTransition) for m in recording.topic("/state")]
    setpoints = recording.topic("/setpoint")
    if viewpoints:
        v = viewpoints[-1]
        lines.append(f"survey: {len(v.viewpoints)} viewpoints at {v.altitude_m:.1f} m, "
                     f"GSD {100 * (v.gsd_m or math.nan):.2f} cm, v_blur "
                     f"{v.v_blur if v.v_blur is not None else math.nan:.2f} m/s")
    if plans:
        p = plans[-1]
        lines.append(f"plan: {p.duration_s:.1f} s with {p.method}, solved in "
                     f"{p.solve_time_s or math.nan:.2f} s")
    survey_start = next((s.time for s in states if s.to_state == "SURVEY"), None)
    survey_end = next((s.time for s in states if s.from_state == "SURVEY"), None)
    if survey_start is not None and survey_end is not None:
        lines.append(f"flown: survey state for {survey_end - survey_start:.1f} s "
                     "(includes the 1.2 s offboard pre-roll)")
    if setpoints:
        lines.append(f"setpoints: {len(setpoints)} sent")
    if triggers:
        speeds = [t.speed for t in triggers if t.speed is not None]
        n_vp = len(viewpoints[-1].viewpoints) if viewpoints else 0
        v_blur = viewpoints[-1].v_blur if viewpoints else None
        ok = sum(1 for t in triggers if t.ok)
        line = f"triggers: {ok}/{n_vp} viewpoints"
        if speeds:
            line += f", max trigger speed {max(speeds):.2f} m/s"
            if v_blur is not None:
                line += f" (v_blur {v_blur:.2f} m/s)"
        lines.append(line)
    else:
        lines.append("triggers: none recorded")
    if states:
        path_of_states = " -> ".join([states[0].from_state, *(s.to_state for s in states)])
        lines.append(f"states: {path_of_states}")
        failures = [s.reason for s in states if s.to_state in ("ABORTING", "REJECTED")]
        if failures:
            lines.append(f"abort/reject reasons: {'; '.join(failures)}")
    return lines


def print_summary(path: Path) -> None:
    for line in summary_lines(path):
        print(f"[demo] {line}")
