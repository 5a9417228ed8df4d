"""The simulator's pure parts: controller, thrust ball, tracking figures, parameters, CLI."""

from __future__ import annotations

import collections
import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys

import pytest
from sim_fixtures import free_udp_port, within

from onboard.sim.params import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    TUNED_GAINS,
    SimParams,
    decode_param_bytes,
    encode_param_value,
    parse_param_assignment,
)
from onboard.sim.physics import (
    ControllerState,
    G,
    Limits,
    Setpoint,
    VehicleState,
    attitude_from_thrust,
    control,
    saturate_thrust,
    step,
)
from onboard.sim.tracking import PX4_TRACKING, LineManoeuvre, TrackingSample, tracking_figures


def fly_line_offline(params: SimParams, rate_hz: float = 50.0) -> dict[str, float]:
    """The line fed at 50 Hz through the same delay + controller + plant the sim uses."""
    line = LineManoeuvre()
    dt = 1.0 / params.physics_rate_hz
    st = VehicleState(position=(0.0, 0.0, -10.0), on_ground=False)
    ctrl = ControllerState()
    lim = Limits(u_max=params.u_max)
    buf: collections.deque[tuple[float, Setpoint]] = collections.deque()
    applied = Setpoint(position=(0.0, 0.0, -10.0))
    samples: list[TrackingSample] = []
    t, next_sp = -1.0, -1.0
    while t < line.t_end + 6.0:
        if t >= next_sp - 1e-9:
            d, v, a = line.along(t)
            buf.append(
                (
                    t,
                    Setpoint(
                        position=(d, 0.0, -10.0), velocity=(v, 0.0, 0.0), acceleration=(a, 0.0, 0.0)
                    ),
                )
            )
            next_sp += 1.0 / rate_hz
        while buf and buf[0][0] <= t - params.setpoint_delay_s:
            applied = buf.popleft()[1]
        f = control(applied, st, ctrl, params.gains, lim, dt)
        st = step(st, f, params.tau_thrust_s, (0.0, 0.0, 0.0), dt, True)
        t += dt
        samples.append(
            TrackingSample(t, st.position[0], st.position[1], math.hypot(*st.velocity[:2]))
        )
    return tracking_figures(line, samples)


def test_default_tracking_matches_px4_within_30_percent() -> None:
    figures = fly_line_offline(SimParams())
    for name, reference in PX4_TRACKING.items():
        assert within(figures[name], reference), (name, figures[name], reference)
    # The measured PX4 bands themselves, where the model is meant to sit.
    assert 0.24 <= figures["lag_s"] <= 0.28
    assert 3.1 <= figures["peak_speed_m_s"] <= 3.4


def test_tracking_responds_to_the_lag_parameters() -> None:
    """The lag is a model parameter, not a constant: halving the delay shortens it."""
    slow = fly_line_offline(SimParams())
    fast = fly_line_offline(SimParams(setpoint_delay_s=0.1))
    assert fast["lag_s"] < slow["lag_s"] - 0.1
    assert fast["error_mean_m"] < slow["error_mean_m"]


def test_thrust_ball_and_tilt_limit() -> None:
    lim = Limits()
    # A huge horizontal demand is cut to the tilt limit, vertical thrust kept for hover.
    f = saturate_thrust((100.0, 0.0, 0.0), lim)
    assert f[2] == pytest.approx(-G)
    assert math.hypot(f[0], f[1]) == pytest.approx(G * math.tan(lim.tilt_max_rad))
    assert math.sqrt(f[0] ** 2 + f[1] ** 2 + f[2] ** 2) <= lim.u_max + 1e-9
    # A huge climb demand saturates at u_max with no room left horizontally.
    f = saturate_thrust((5.0, 0.0, -100.0), lim)
    assert f[2] == pytest.approx(-lim.u_max)
    assert f[0] == pytest.approx(0.0)
    # Free fall demand keeps the rotors at u_min (never idle).
    assert saturate_thrust((0.0, 0.0, 50.0), lim)[2] == pytest.approx(-lim.u_min)


def test_velocity_limits_apply_in_position_control() -> None:
    lim = Limits()
    st = VehicleState(position=(0.0, 0.0, -10.0), on_ground=False)
    ctrl = ControllerState()
    sp = Setpoint(position=(1000.0, 0.0, -200.0))
    dt = 0.004
    for _ in range(int(30 / dt)):
        st = step(st, control(sp, st, ctrl, TUNED_GAINS, lim, dt), 0.1, (0.0, 0.0, 0.0), dt, True)
    assert math.hypot(st.velocity[0], st.velocity[1]) <= lim.xy_vel_max + 0.2
    assert -st.velocity[2] <= lim.z_vel_max_up + 0.2
    assert st.velocity[0] > 0.9 * lim.xy_vel_max


def test_attitude_follows_thrust_direction() -> None:
    roll, pitch, yaw = attitude_from_thrust((0.0, 0.0, -G), 0.3)
    assert (roll, pitch) == (pytest.approx(0.0, abs=1e-12), pytest.approx(0.0, abs=1e-12))
    assert yaw == pytest.approx(0.3)
    # Accelerating north: thrust tilts north, the nose pitches down (negative pitch).
    _roll, pitch, _ = attitude_from_thrust((3.0, 0.0, -G), 0.0)
    assert pitch == pytest.approx(-math.atan2(3.0, G))
    # Accelerating east: roll right (positive).
    roll, _p, _ = attitude_from_thrust((0.0, 3.0, -G), 0.0)
    assert roll == pytest.approx(math.atan2(3.0, G))


def test_disarmed_vehicle_rests_on_ground() -> None:
    st = VehicleState(position=(0.0, 0.0, -1.0), on_ground=False)
    for _ in range(500):
        st = step(st, (0.0, 0.0, -30.0), 0.1, (0.0, 0.0, 0.0), 0.004, False)
    assert st.on_ground and st.position[2] == 0.0 and st.velocity == (0.0, 0.0, 0.0)


def test_int32_parameters_are_bytewise() -> None:
    # PX4's PARAM_ENCODE_BYTEWISE: the float's bytes are the int32's bytes.
    encoded = encode_param_value(MAV_PARAM_TYPE_INT32, 1)
    assert encoded == pytest.approx(1.4e-45, rel=0.1)
    raw = struct.pack("<f", encoded)
    assert decode_param_bytes(MAV_PARAM_TYPE_INT32, raw) == 1.0
    assert encode_param_value(MAV_PARAM_TYPE_REAL32, 2.5) == 2.5


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("TRIG_MODE", "NAME=VALUE"),
        ("NOPE=1", "unknown parameter"),
        ("TRIG_MODE=abc", "not a number"),
        ("TRIG_MODE=1.5", "INT32"),
    ],
)
def test_bad_boot_params_are_named(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_param_assignment(text)


def test_good_boot_param_parses() -> None:
    assert parse_param_assignment("trig_mode=1") == ("TRIG_MODE", 1.0)


@pytest.mark.parametrize(
    ("field", "value"),
    [("u_max", 5.0), ("physics_rate_hz", 0.0), ("home_lat_deg", 91.0), ("battery_percent", 101.0)],
)
def test_bad_sim_params_name_the_field(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        SimParams(**{field: value})


def test_cli_process_ready_line_control_socket_and_sigterm() -> None:
    """``onboard sim`` as a process: ready line, JSON control requests, clean SIGTERM."""
    target = free_udp_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "onboard.cli",
            "sim",
            "--target",
            f"127.0.0.1:{target}",
            "--local-port",
            "0",
            "--param",
            "TRIG_MODE=1",
            "--control-port",
            "0",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert proc.stdout is not None
        ready = json.loads(proc.stdout.readline())
        assert ready["ready"] is True
        assert ready["mavsdk_url"] == f"udpin://127.0.0.1:{target}"
        assert ready["boot_params"] == {"TRIG_MODE": 1.0}
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(2.0)
            ctl = ("127.0.0.1", ready["control_port"])
            s.sendto(json.dumps({"fault": "battery", "percent": 15}).encode(), ctl)
            assert json.loads(s.recv(65535)) == {"ok": True}
            s.sendto(json.dumps({"fault": "battery", "percent": 150}).encode(), ctl)
            bad = json.loads(s.recv(65535))
            assert bad["ok"] is False and "percent" in bad["error"]
            s.sendto(json.dumps({"query": "snapshot"}).encode(), ctl)
            snap = json.loads(s.recv(65535))["snapshot"]
            assert snap["mode"] == "HOLD" and snap["armed"] is False
            assert snap["battery_percent"] == pytest.approx(15.0, abs=0.1)
            s.sendto(b"not json", ctl)
            assert json.loads(s.recv(65535))["ok"] is False
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_cli_rejects_bad_param_with_its_name() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "onboard.cli", "sim", "--param", "TRIG_MODE=x"],
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert proc.returncode == 2
    assert "TRIG_MODE" in proc.stderr
