"""The simulator's pure parts: SIH airframe, PX4 control cascade, twin manoeuvres,
parameters, CLI.

Tolerances come from the twin runs on PX4 v1.16 SITL (SIH, default parameters), flown by
tests/px4/twin_client.py; PX4's figures (``PX4_V116_MEASURED``, horizontal RMS / p95 /
max in m, flown time in s):

- 3 m/s line, smooth braking: 0.867 / 1.41 / 1.455, 20.7 s (another run 0.945 / 1.605 / 1.664)
- 3 m/s line, abrupt stop: 0.956 / 1.544 / 1.605, 21.0 s (0.933 / 1.456 / 1.503)
- 10 m/s dash: 4.401 / 8.49 / 8.774, 24.0 s (4.313 / 7.351 / 7.544)
- 90 deg corner at 5 m/s: 1.611 / 3.298 / 3.691, 19.3 s (1.694 / 3.243 / 3.413)

The simulator flown offline (the same model the autopilot steps, 250 Hz, setpoints at
50 Hz) must land in issue 10's band: 25 % of PX4, or 0.2 m where PX4 is under 0.8 m.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys

import pytest
from sim_fixtures import free_udp_port

from onboard.commands import sim as sim_command
from onboard.commands.sim import DEFAULT_SENSOR_NOISE_SEED
from onboard.sim.airframe import Airframe, G, RigidBody, step_airframe
from onboard.sim.events import EVENT_FAILSAFE_ENTER_GENERIC, event_payload, offboard_loss_event
from onboard.sim.manoeuvres import (
    PX4_V116_MEASURED,
    Manoeuvre,
    SpeedProfile,
    tracking_figures,
    twin_manoeuvres,
    within_band,
)
from onboard.sim.offline import fly_profile, hovering
from onboard.sim.params import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    SimParams,
    decode_param_bytes,
    encode_param_value,
    parse_param_assignment,
)
from onboard.sim.physics import Setpoint
from onboard.sim.px4_control import _limit_tilt

START = (0.0, 0.0, -10.0)


def _fly(m: Manoeuvre, **params: float) -> dict[str, float]:
    m = m.at_origin(START)
    pos, _vel = fly_profile(m, START, params)
    return tracking_figures(m, pos)


@pytest.mark.parametrize("manoeuvre", twin_manoeuvres(), ids=lambda m: m.name)
def test_twin_manoeuvre_within_px4_band(manoeuvre: Manoeuvre) -> None:
    sim = _fly(manoeuvre)
    px4 = PX4_V116_MEASURED[manoeuvre.name]
    outside = {k: (round(sim[k], 3), v) for k, v in px4.items() if not within_band(sim[k], v)}
    assert not outside, outside


def test_drag_is_what_makes_the_lag() -> None:
    """PX4 SITL with SIH_KDV = 0 tracks far better; so does the model. Measured on PX4
    (twin client, ``PX4_PARAM_SIH_KDV=0``), dash RMS / p95 / max: 0.365 / 0.635 / 0.744 m
    against 4.4 / 8.5 / 8.8 m with drag; the model: 0.18 / 0.41 / 0.47 against 3.7 / 6.7 /
    6.8. (Without drag PX4's figures are mostly its hover wander, 0.2-0.6 m in the hold,
    which the model, having no estimator noise, does not have.)"""
    m = twin_manoeuvres()[2]  # the dash
    with_drag, no_drag = _fly(m), _fly(m, SIH_KDV=0.0)
    assert no_drag["rms_h_m"] < 0.5 * with_drag["rms_h_m"], (no_drag, with_drag)


def _steady(setpoint: Setpoint, seconds: float, **params: float):
    mc = hovering(START, params)
    dt = 0.004
    for _ in range(int(seconds / dt)):
        mc.step(setpoint, 0.0, dt, True)
    return mc


def test_steady_speed_tilt_balances_drag() -> None:
    """At constant speed the rotor thrust's horizontal part is exactly SIH's drag (PX4
    does not know the drag: its velocity integrator, MPC_XY_VEL_I_ACC, takes ~7 s)."""
    mc = _steady(Setpoint(velocity=(5.0, 0.0, 0.0), position=(None, None, -10.0)), 40.0)
    assert mc.velocity[0] == pytest.approx(5.0, abs=0.05)
    roll, pitch, _yaw = mc.attitude_rpy
    assert math.tan(-pitch) == pytest.approx(1.0 * 5.0 / (1.0 * G), rel=0.03)
    assert abs(roll) < 0.01


def test_tilt_limit_caps_speed_below_mpc_xy_vel_max() -> None:
    """45 deg of tilt against 1 N/(m/s) of drag: about g tan 45 / k = 9.8 m/s, not 12."""
    mc = _steady(Setpoint(position=(2000.0, 0.0, -10.0)), 30.0)
    speed = math.hypot(mc.velocity[0], mc.velocity[1])
    assert 9.3 < speed < 9.85, speed
    roll, pitch, _ = mc.attitude_rpy
    assert math.degrees(math.acos(math.cos(roll) * math.cos(pitch))) <= 45.5
    fast = _steady(Setpoint(position=(2000.0, 0.0, -10.0)), 20.0, SIH_KDV=0.0)
    assert math.hypot(fast.velocity[0], fast.velocity[1]) == pytest.approx(12.0, abs=0.3)


def test_climb_limited_by_mpc_z_vel_max_up() -> None:
    mc = _steady(Setpoint(position=(0.0, 0.0, -200.0)), 15.0)
    assert -mc.velocity[2] == pytest.approx(3.0, abs=0.1)


def test_limit_tilt_keeps_direction() -> None:
    bz = _limit_tilt((0.9, 0.0, math.sqrt(1 - 0.81)), math.radians(45.0))
    assert math.degrees(math.acos(bz[2])) == pytest.approx(45.0)
    assert bz[1] == 0.0 and bz[0] > 0.0


def test_hover_thrust_is_sih_weight_over_rotor_thrust() -> None:
    assert Airframe().hover_thrust == pytest.approx(9.81 / 20.0)
    mc = _steady(Setpoint(position=START), 5.0)
    assert mc.position == pytest.approx(START, abs=0.01)
    assert sum(mc.body.motors) / 4 == pytest.approx(Airframe().hover_thrust, rel=0.01)


def test_disarmed_vehicle_rests_on_ground() -> None:
    body = RigidBody(position=(0.0, 0.0, -1.0), on_ground=False)
    for _ in range(500):
        step_airframe(body, Airframe(), (1.0, 1.0, 1.0, 1.0), 0.004)  # spins down, then:
        body.motors = [0.0] * 4
    assert body.on_ground and body.position[2] == 0.0 and body.velocity == (0.0, 0.0, 0.0)


@pytest.mark.parametrize(("field", "value"), [("t_max", 2.0), ("mass", 0.0), ("kdv", -1.0)])
def test_bad_airframe_names_the_field(field: str, value: float) -> None:
    with pytest.raises(ValueError, match="SIH_T_MAX" if field == "t_max" else field):
        Airframe(**{field: value})


def test_speed_profile_is_continuous_and_reaches_the_end() -> None:
    p = SpeedProfile(30.0, 3.0, 3.0)
    assert p.along(p.ramp_s) == pytest.approx((p.ramp_length_m, 3.0, 0.0), abs=1e-9)
    assert p.along(p.end_s - 1e-9)[0] == pytest.approx(30.0, abs=1e-6)
    ts = [k * 0.01 for k in range(int(p.end_s * 100))]
    accs = [p.along(t)[2] for t in ts]
    assert max(abs(a - b) for a, b in itertools.pairwise(accs)) < 0.05
    with pytest.raises(ValueError, match="ramps"):
        SpeedProfile(3.0, 3.0, 3.0)


def test_offboard_loss_event_is_px4s() -> None:
    """Bytes as PX4 v1.16 SITL sent them on the wire (id 31382480, levels 66)."""
    ev = offboard_loss_event(6 << 16, 0)
    assert ev.id == EVENT_FAILSAFE_ENTER_GENERIC == 31382480
    assert ev.log_levels == 66
    assert ev.as_list()[:5] == [0, 0, 6, 0, 2] and len(ev.arguments) == 40
    assert len(event_payload(ev, 18704, 19)) == 53
    assert offboard_loss_event(6 << 16, 4).as_list()[4] == 7  # COM_OBL_RC_ACT 4: land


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


def test_good_boot_params_parse() -> None:
    assert parse_param_assignment("trig_mode=1") == ("TRIG_MODE", 1.0)
    assert parse_param_assignment("SIH_KDV=0") == ("SIH_KDV", 0.0)
    assert parse_param_assignment("MPC_XY_VEL_P_ACC=2.5") == ("MPC_XY_VEL_P_ACC", 2.5)


@pytest.mark.parametrize(
    ("field", "value"),
    [("physics_rate_hz", 0.0), ("home_lat_deg", 91.0), ("battery_percent", 101.0)],
)
def test_bad_sim_params_name_the_field(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        SimParams(**{field: value})


@pytest.mark.parametrize(
    ("argv", "seed"),
    [([], DEFAULT_SENSOR_NOISE_SEED), (["--sensor-noise", "7"], 7), (["--true-state"], None)],
)
def test_cli_flies_on_the_estimate_unless_told_the_true_state(
    argv: list[str], seed: int | None
) -> None:
    parser = argparse.ArgumentParser()
    sim_command.add_arguments(parser)
    assert sim_command.sensor_noise_seed(parser.parse_args(argv)) == seed


def test_cli_refuses_a_seed_and_the_true_state_together(
    capsys: pytest.CaptureFixture[str],
) -> None:
    parser = argparse.ArgumentParser()
    sim_command.add_arguments(parser)
    with pytest.raises(SystemExit):
        parser.parse_args(["--true-state", "--sensor-noise", "3"])
    assert "not allowed with argument" in capsys.readouterr().err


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
        # PX4 SITL flies on EKF2's estimate from noisy sensors; so does this, by default
        assert ready["sensor_noise_seed"] == DEFAULT_SENSOR_NOISE_SEED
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


def test_cli_refuses_an_airframe_that_cannot_fly() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "onboard.cli", "sim", "--param", "SIH_T_MAX=1", "--local-port", "0"],
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert proc.returncode == 2
    assert "SIH_T_MAX" in proc.stderr and "cannot lift" in proc.stderr


def test_airframe_parameters_change_in_flight() -> None:
    """A PARAM_SET of SIH_KDV acts at once, as SIH re-reads its parameters."""
    mc = hovering(START)
    mc.set_airframe(Airframe(kdv=0.0))
    sp = Setpoint(velocity=(5.0, 0.0, 0.0), position=(None, None, -10.0))
    for _ in range(int(10.0 / 0.004)):
        mc.step(sp, 0.0, 0.004, True)
    assert abs(mc.attitude_rpy[1]) < 0.01  # no drag: cruising needs no tilt


def test_boot_params_reach_the_airframe_and_controller() -> None:
    """``onboard sim --param SIH_KDV=0`` flies SIH without drag, PX4 gains from the table."""
    from onboard.sim import SimulatedAutopilot

    sim = SimulatedAutopilot(
        SimParams(),
        local_port=0,
        target=("127.0.0.1", free_udp_port()),
        boot_params={"SIH_KDV": 0.0, "MPC_XY_P": 1.2},
    )
    try:
        assert sim._state.airframe.kdv == 0.0
        assert sim._state.position_control.params["MPC_XY_P"] == 1.2
        assert sim.param("SIH_MASS") == 1.0
    finally:
        sim.stop()
