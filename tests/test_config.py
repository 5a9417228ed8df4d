"""The config loader refuses what it cannot fly, naming the key."""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest

from onboard.config import (
    DEFAULT_CONFIG_PATH,
    Config,
    ConfigError,
    config_from_dict,
    load_config,
)


def test_documented_defaults_equal_struct_defaults() -> None:
    # An installed package without config/ must fly exactly the documented values.
    assert load_config() == Config()


def test_every_default_key_is_commented() -> None:
    lines = DEFAULT_CONFIG_PATH.read_text().splitlines()
    for i, line in enumerate(lines):
        stripped = line.strip()
        if stripped and not stripped.startswith(("#", "[")) and "=" in stripped:
            assert lines[i - 1].strip().startswith("#"), f"undocumented key: {stripped}"


def test_user_file_merges_key_by_key(tmp_path: Path) -> None:
    user = tmp_path / "user.toml"
    user.write_text('vehicle_id = "alpha-7"\n[limits]\nv_max = 6.5\n')
    config = load_config(user)
    assert config.vehicle_id == "alpha-7"
    assert config.limits.v_max == 6.5
    assert config.limits.u_max == Config().limits.u_max  # untouched keys keep their defaults
    assert config.vehicle == Config().vehicle


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"limits": {"u_max": 9.0}}, "limits.u_max: must be > 9.81 (the vehicle could not hover)"),
        ({"limits": {"u_max": "fast"}}, "limits.u_max: Expected `float`, got `str`"),
        ({"limits": {"v_max": 0.0}}, "limits.v_max: must be >= 0.001 m/s"),
        # under the planner's least speed limit: refused at start, not by the planner in flight
        ({"limits": {"v_max": 1e-4}}, "limits.v_max: must be >= 0.001 m/s"),
        ({"limits": {"v_max_down": 1e-4}}, "limits.v_max_down: must be in [0.001, 40] m/s"),
        ({"limits": {"vmax": 3.0}}, "limits.vmax: unknown key"),
        ({"colour": "red"}, "colour: unknown key"),
        ({"survey": {"overlap_front": 0.99}}, "survey.overlap_front: must be in [0, 0.95]"),
        (
            {"vehicle": {"setpoint_rate_hz": 2.0}},
            "vehicle.setpoint_rate_hz: must be in [10, 100] Hz",
        ),
        ({"vehicle": {"offboard_preroll_s": 0.5}}, "vehicle.offboard_preroll_s: must be > 1 s"),
        ({"vehicle": {"connection_url": "14540"}}, "vehicle.connection_url: must be a MAVSDK URL"),
        ({"mission": {"end_action": "crash"}}, "mission.end_action: Invalid enum value 'crash'"),
        ({"camera": {"backend": "gpio"}}, "camera.backend: Invalid enum value 'gpio'"),
        (
            {"zenoh": {"listen": ["127.0.0.1:7447"]}},
            "zenoh.listen: '127.0.0.1:7447' is not a Zenoh endpoint",
        ),
        ({"record": {"flush_interval_s": 5.0}}, "record.flush_interval_s: must be in (0, 1] s"),
        (
            {"geofence": {"min_altitude_m": 200.0}},
            "geofence.min_altitude_m: must be > 0 m and below max_altitude_m",
        ),
        ({"vehicle_id": "drone/1"}, "vehicle_id: must be 1-64 letters"),
        ({"limits": {"u_max": float("nan")}}, "limits.u_max: must be a finite number"),
        ({"battery": {"min_percent": 120.0}}, "battery.min_percent: must be in [0, 100] %"),
    ],
)
def test_bad_values_are_refused_with_the_key_path(data: dict, message: str) -> None:
    with pytest.raises(ConfigError) as raised:
        config_from_dict(data)
    assert str(raised.value).startswith(message)


def test_bad_user_file_names_the_file_and_key(tmp_path: Path) -> None:
    user = tmp_path / "bad.toml"
    user.write_text("[limits]\nu_max = 5.0\n")
    with pytest.raises(ConfigError, match=r"bad\.toml: limits\.u_max: must be > 9\.81"):
        load_config(user)


def test_unparsable_and_missing_files_are_refused(tmp_path: Path) -> None:
    broken = tmp_path / "broken.toml"
    broken.write_text("[limits\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(broken)
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "absent.toml")


def test_config_is_frozen() -> None:
    config = Config()
    with pytest.raises(AttributeError):
        config.limits.u_max = 20.0  # type: ignore[misc]
    assert msgspec.structs.asdict(config)["limits"].u_max == 16.0
