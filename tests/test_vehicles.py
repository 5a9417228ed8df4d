"""Vehicle profiles (onboard/resources/vehicles.toml): what the planner plans for, refused when wrong."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from onboard.config import Config, ConfigError, config_from_dict, load_config
from onboard.mission.planner import PlanningJob, run_planning_job
from onboard.planning.planfile import trajectory_from_plan_json
from onboard.vehicles import (
    DEFAULT_VEHICLE_LIBRARY_PATH,
    check_against_profile,
    load_vehicle_library,
    planner_airframe,
    vehicle_profile,
)

PX4 = Path.home() / ".cache/px4/PX4-Autopilot"

GOOD = """
[test-quad]
model = "a test airframe"
mass_kg = 2.0
max_specific_thrust_n_per_kg = 25.0
drag_per_s = 0.5
tilt_max_deg = 35.0
v_max_horizontal = 10.0
v_max_up = 2.0
v_max_down = 1.0
"""


def _library(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "vehicles.toml"
    path.write_text(text)
    return path


def test_the_default_profile_is_px4_sih_and_the_default_config_flies_it() -> None:
    config = load_config()
    profile = vehicle_profile(config)
    assert profile.name == "px4-sih-quadx" == Config().vehicle.profile
    assert (profile.mass_kg, profile.max_specific_thrust_n_per_kg, profile.drag_per_s) == (
        1.0,
        20.0,
        1.0,
    )
    assert (profile.tilt_max_deg, profile.v_max_horizontal) == (45.0, 12.0)
    assert (profile.v_max_up, profile.v_max_down) == (3.0, 1.5)
    airframe = planner_airframe(config, profile)
    # planner.thrust_fraction 0.8 of 4 x SIH_T_MAX / SIH_MASS
    assert airframe.u_max == pytest.approx(16.0)
    # planner.tilt_margin_deg 10 below PX4's MPC_TILTMAX_AIR, so PX4 keeps authority to track
    assert airframe.drag_per_s == 1.0 and airframe.tilt_max_deg == 35.0


@pytest.mark.skipif(not PX4.exists(), reason="no PX4 checkout to read the defaults from")
def test_sih_profile_matches_the_px4_sources() -> None:
    def param(path: str, name: str) -> float:
        text = (PX4 / path).read_text()
        match = re.search(rf"PARAM_DEFINE_FLOAT\({name},\s*([0-9.]+)f?\)", text)
        assert match, name
        return float(match.group(1))

    sih = "src/modules/simulation/simulator_sih/sih_params.c"
    mpc = "src/modules/mc_pos_control/multicopter_position_control_limits_params.c"
    profile = load_vehicle_library()["px4-sih-quadx"]
    assert profile.mass_kg == param(sih, "SIH_MASS")
    assert profile.max_specific_thrust_n_per_kg == 4 * param(sih, "SIH_T_MAX") / profile.mass_kg
    assert profile.drag_per_s == param(sih, "SIH_KDV") / profile.mass_kg
    assert profile.tilt_max_deg == param(mpc, "MPC_TILTMAX_AIR")
    assert profile.v_max_horizontal == param(mpc, "MPC_XY_VEL_MAX")
    assert profile.v_max_up == param(mpc, "MPC_Z_VEL_MAX_UP")
    assert profile.v_max_down == param(mpc, "MPC_Z_VEL_MAX_DN")


def test_px4s_gazebo_x500_plans_with_a_sane_thrust_margin() -> None:
    """The X500 of PX4's Gazebo model: 2.06 kg, 4 x 8.55 N; the planner gets 0.8 of that,
    which still hovers at the tilt it plans with."""
    config = config_from_dict({"vehicle": {"profile": "px4-gz-x500"}})
    profile = vehicle_profile(config)
    assert profile.mass_kg == pytest.approx(2.0 + 4 * 0.016076923, abs=1e-4)
    assert profile.max_specific_thrust_n_per_kg == pytest.approx(
        4 * 8.54858e-06 * 1000.0**2 / profile.mass_kg, rel=1e-4
    )
    assert 1.5 < profile.max_specific_thrust_n_per_kg / 9.81 < 2.0  # thrust-to-weight
    assert profile.drag_per_s == pytest.approx(0.120, abs=5e-4)
    assert profile.tracking_lag_s is None  # not measured: left out
    airframe = planner_airframe(config, profile)
    assert airframe.u_max == pytest.approx(0.8 * profile.max_specific_thrust_n_per_kg)
    assert airframe.tilt_max_deg == 35.0
    assert airframe.u_max * math.cos(math.radians(airframe.tilt_max_deg)) > 9.81  # hovers tilted
    params = profile.px4_params()
    assert params["SIH_T_MAX"] == pytest.approx(8.549, abs=1e-3)  # per rotor, N


@pytest.mark.skipif(not PX4.exists(), reason="no PX4 checkout to read the airframe from")
def test_gz_x500_airframe_leaves_the_limits_at_px4s_defaults() -> None:
    text = (PX4 / "ROMFS/px4fmu_common/init.d-posix/airframes/4001_gz_x500").read_text()
    for name in ("MPC_TILTMAX_AIR", "MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN"):
        assert name not in text
    x500 = load_vehicle_library()["px4-gz-x500"]
    sih = load_vehicle_library()["px4-sih-quadx"]  # PX4's defaults, checked above
    assert (x500.tilt_max_deg, x500.v_max_horizontal) == (sih.tilt_max_deg, sih.v_max_horizontal)
    assert (x500.v_max_up, x500.v_max_down) == (sih.v_max_up, sih.v_max_down)


def test_every_profile_number_has_a_stated_source() -> None:
    lines = DEFAULT_VEHICLE_LIBRARY_PATH.read_text().splitlines()
    for i, line in enumerate(lines):
        stripped = line.strip()
        if stripped.startswith("#") or "=" not in stripped or stripped.startswith("model"):
            continue
        above = [x.strip() for x in lines[max(0, i - 3) : i]]
        assert any(x.startswith("#") for x in above), f"no source above: {stripped}"


def test_unknown_profile_is_refused_with_the_known_ones(tmp_path: Path) -> None:
    user = tmp_path / "user.toml"
    user.write_text('[vehicle]\nprofile = "x9000"\n')
    with pytest.raises(ConfigError) as info:
        load_config(user)
    assert "vehicle.profile: unknown profile 'x9000' (known: px4-gz-x500, px4-sih-quadx)" in str(
        info.value
    )


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"planner": {"thrust_fraction": 1.2}}, "planner.thrust_fraction: must be in [0.3, 1]"),
        ({"planner": {"thrust_fraction": 0.0}}, "planner.thrust_fraction: must be in [0.3, 1]"),
        ({"vehicle": {"profile": ""}}, "vehicle.profile: must name a profile"),
    ],
)
def test_bad_vehicle_keys_name_the_key(data: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        config_from_dict(data)


def test_configured_limits_may_not_be_heavier_than_the_profile(tmp_path: Path) -> None:
    user = tmp_path / "user.toml"
    user.write_text("[limits]\nu_max = 18.0\n")
    with pytest.raises(ConfigError, match=r"limits\.u_max: 18 N/kg is above planner"):
        load_config(user)
    # a fraction that leaves too little thrust to hover at the tilt limit is refused too
    user.write_text("[planner]\nthrust_fraction = 0.5\n[limits]\nu_max = 10.0\n")
    with pytest.raises(ConfigError, match=r"planner\.thrust_fraction: .*cannot hover"):
        load_config(user)
    # lighter is fine, and the planner then flies the lighter value
    user.write_text("[limits]\nu_max = 14.5\n")
    config = load_config(user)
    assert planner_airframe(config, vehicle_profile(config)).u_max == 14.5


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("drag_per_s = 0.5", "drag_per_s = -0.1"), "test-quad.drag_per_s: must be in [0, 10]"),
        (("tilt_max_deg = 35.0", "tilt_max_deg = 90.0"), "test-quad.tilt_max_deg: must be in"),
        (("tilt_max_deg = 35.0", "tilt_max_deg = 0"), "test-quad.tilt_max_deg: must be in"),
        (("tilt_max_deg = 35.0", "tilt_max_deg = 70.0"), "test-quad.tilt_max_deg: 25 N/kg cannot"),
        (
            ("max_specific_thrust_n_per_kg = 25.0", "max_specific_thrust_n_per_kg = 9.0"),
            "test-quad.max_specific_thrust_n_per_kg: must be in",
        ),
        (("v_max_up = 2.0", "v_max_up = 0.0"), "test-quad.v_max_up: must be in [0.001, 40]"),
        (("mass_kg = 2.0", 'mass_kg = "heavy"'), "test-quad.mass_kg: must be a number"),
        (("mass_kg = 2.0", "weight_kg = 2.0"), "test-quad.weight_kg: unknown key"),
        (("v_max_down = 1.0", ""), "test-quad.v_max_down: missing"),
    ],
)
def test_bad_profiles_name_the_file_profile_and_key(tmp_path: Path, edit, message) -> None:
    path = _library(tmp_path, GOOD.replace(*edit))
    with pytest.raises(ConfigError) as info:
        load_vehicle_library(path)
    assert str(info.value).startswith(str(path)) and message in str(info.value)


def test_a_good_library_loads_and_is_checked_against_the_config(tmp_path: Path) -> None:
    library = load_vehicle_library(_library(tmp_path, GOOD))
    config = config_from_dict({"vehicle": {"profile": "test-quad"}})
    profile = vehicle_profile(config, library)
    assert profile.tracking_lag_s is None and profile.model == "a test airframe"
    check_against_profile(config, profile)  # 16 <= 0.8 x 25
    airframe = planner_airframe(config, profile)
    assert (airframe.v_max_up, airframe.v_max_down) == (2.0, 1.0)  # the profile's are lighter


def test_the_planning_job_flies_the_profile_and_plan_json_carries_it() -> None:
    config = load_config()
    airframe = planner_airframe(config, vehicle_profile(config))
    job = PlanningJob(
        waypoints_ned=[
            [0.0, 0.0, -20.0],
            [0.0, 40.0, -20.0],
            [30.0, 40.0, -20.0],
            [30.0, 0.0, -20.0],
        ],
        start_position_ned=[0.0, 0.0, -20.0],
        u_max=airframe.u_max,
        v_max=10.0,
        v_max_up=airframe.v_max_up,
        v_max_down=airframe.v_max_down,
        v_blur=4.0,
        switching_points=3,
        min_thrust_up=0.0,
        time_limit_s=30.0,
        drag_per_s=airframe.drag_per_s,
        tilt_max_deg=airframe.tilt_max_deg,
        v_max_horizontal=airframe.v_max_horizontal,
    )
    doc = run_planning_job(job)
    assert doc["verification"]["ok"] and doc["drag_per_s"] == 1.0
    # the profile's 45 deg less planner.tilt_margin_deg
    assert doc["problem"]["tilt_max_deg"] == 35.0 and doc["problem"]["v_max_horizontal"] == 12.0
    assert doc["verification"]["max_tilt_deg"] <= 35.0 + 1e-4
    trajectory = trajectory_from_plan_json(doc)
    assert trajectory.drag_per_s == 1.0
    ends = trajectory.sample(trajectory.waypoint_times).position
    assert max(abs(ends - job.waypoints_ned).ravel()) < 0.01  # integrated with its drag
