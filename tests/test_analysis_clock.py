"""The setpoint stream's health is judged on the daemon's monotonic clock, which a step of the
wall clock during the flight (NTP or GPS time setting a companion computer's clock) does not
move; recordings from before the field keep the wall clock."""

from __future__ import annotations

from pathlib import Path

import pytest

from onboard.analysis import analyze_recording
from onboard.comms.messages import (
    PlanPiece,
    PlanRecord,
    SetpointRecord,
    ViewpointRecord,
    ViewpointsRecord,
)
from onboard.mission.records import setpoint_record
from onboard.record.writer import McapRecorder, mission_metadata
from onboard.vehicle.streamer import StreamedSetpoint

T0 = 1.7e9  # UNIX time of trajectory t = 0
MONOTONIC0 = 5000.0  # the daemon's monotonic clock at t = 0 (any origin)
STEP_S = 0.7  # the wall clock jumps forward by this much halfway through


def _setpoint(k: int, *, with_monotonic: bool) -> SetpointRecord:
    """Setpoint ``k`` of a hover stream sent on time at 50 Hz, the wall clock STEP_S ahead
    from k = 75 on."""
    t = k * 0.02
    late_s = 0.0005
    return SetpointRecord(
        send_time=T0 + t + (STEP_S if k >= 75 else 0.0),
        send_monotonic_s=MONOTONIC0 + t + late_s if with_monotonic else None,
        late_s=late_s,
        t=t,
        position_ned=(2.0, 0.0, -5.0),
        velocity_ned=(0.0, 0.0, 0.0),
        acceleration_ned=(0.0, 0.0, -9.81),
    )


def _recording(directory: Path, *, with_monotonic: bool) -> Path:
    recorder = McapRecorder(directory, "t", mission_metadata(mission_id="t"), flush_interval_s=0.1)
    recorder.write(
        "/survey/viewpoints",
        ViewpointsRecord(
            mission_id="t",
            viewpoints=[ViewpointRecord(index=0, position_ned=(2.0, 0.0, -5.0), max_speed=3.0)],
            altitude_m=5.0,
            gsd_m=0.01,
            v_blur=3.0,
        ),
    )
    recorder.write(
        "/survey/plan",
        PlanRecord(
            start_position=(0.0, 0.0, -5.0),
            start_velocity=(0.0, 0.0, 0.0),
            pieces=[
                PlanPiece(dt=1.5, thrust=(2.0, 0.0, -9.81)),
                PlanPiece(dt=1.5, thrust=(-2.0, 0.0, -9.81)),
            ],
            waypoint_piece_index=[0],
            waypoint_times=[1.5],
            duration_s=3.0,
            method="test",
        ),
    )
    for k in range(151):
        recorder.write("/setpoint", _setpoint(k, with_monotonic=with_monotonic))
    summary = recorder.close()
    assert summary.path is not None
    return summary.path


def test_a_wall_clock_step_is_no_gap_in_the_stream(tmp_path: Path) -> None:
    analysis, series, _data = analyze_recording(_recording(tmp_path, with_monotonic=True))
    stream = analysis.setpoint_stream
    assert stream is not None and series is not None
    assert stream.gaps == ()
    assert stream.max_interval_s == pytest.approx(0.02, abs=1e-6)
    assert stream.rate_hz == pytest.approx(50.0, rel=1e-6)
    assert float(series.setpoint_intervals_s.max()) == pytest.approx(0.02, abs=1e-6)


def test_a_recording_from_before_the_field_keeps_the_wall_clock(tmp_path: Path) -> None:
    analysis, _series, _data = analyze_recording(_recording(tmp_path, with_monotonic=False))
    stream = analysis.setpoint_stream
    assert stream is not None
    assert [round(gap.length_s, 6) for gap in stream.gaps] == [round(0.02 + STEP_S, 6)]


def test_the_daemon_records_the_monotonic_send_time() -> None:
    sent = StreamedSetpoint(
        seq=3,
        phase="track",
        t_traj=1.0,
        position=(1.0, 2.0, -3.0),
        velocity=(0.0, 1.0, 0.0),
        acceleration=(0.0, 0.0, -9.81),
        yaw_deg=0.0,
        deadline_s=812.5,
        sent_monotonic_s=812.5025,
        sent_utc_s=T0,
    )
    record = setpoint_record(sent)
    assert record.send_monotonic_s == 812.5025
    assert record.send_time == T0
    assert record.late_s == pytest.approx(0.0025)
