"""Typed daemon configuration.

The documented defaults live in ``onboard/resources/onboard.toml`` (package data, read
through importlib.resources); the struct defaults below mirror them (a test keeps the two
equal), so the documented values fly whether or not the file is read. A user file is
merged over the defaults key by key; anything unknown, mistyped or out of range is refused
with the full key path, so a typo can never silently fly a default.
"""

from __future__ import annotations

import ipaddress
import math
import re
import sys
from pathlib import Path
from typing import Any, Literal

import msgspec

from onboard.constants import GRAVITY as G
from onboard.constants import MIN_SPEED_M_S
from onboard.decoding import field_problem, join_path
from onboard.resources import Traversable, resource
from onboard.vehicle.trigger_rules import TriggerRules

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10 on the Jetson
    import tomli as tomllib  # type: ignore[import-not-found]  # only installed on 3.10

REPO_CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"
"""A checkout's config/: the drone's example config, the access-control notes and the
Foxglove layout, for people and tests. The package reads nothing from it."""
DEFAULT_CONFIG_PATH = resource("onboard.toml")


class ConfigError(ValueError):
    """A configuration value is unusable; the message starts with the key path."""


def _require(ok: bool, key: str, message: str) -> None:
    if not ok:
        raise ValueError(f"{key}: {message}")


def _finite(*pairs: tuple[str, float]) -> None:
    for key, value in pairs:
        _require(math.isfinite(value), key, "must be a finite number")


def _is_loopback_host(host: str | None) -> bool:
    """True only for an address that cannot be reached from another machine.

    Names other than ``localhost`` are not resolved (the answer could change after start),
    so they count as remote; an empty host (``udp://:14540``) means every interface.
    """
    if not host:
        return False
    host = host.strip("[]")
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


_MAVSDK_NETWORK_URL = re.compile(
    r"^(?:udpin|udpout|udp|tcpin|tcpout|tcp)://(?P<host>\[[^\]]*\]|[^:/]*)"
)


def mavlink_url_is_local(url: str) -> bool:
    """A MAVSDK URL on a serial port or on loopback: no other machine can speak MAVLink to it."""
    if url.startswith("serial://"):
        return True
    match = _MAVSDK_NETWORK_URL.match(url)
    return match is not None and _is_loopback_host(match.group("host"))


def zenoh_endpoint_is_local(endpoint: str) -> bool:
    """A Zenoh endpoint (``tcp/HOST:PORT[?metadata][#config]``) reachable only from this machine."""
    protocol, _, address = endpoint.partition("/")
    if protocol == "unixsock-stream":
        return True
    address = re.split(r"[?#]", address, maxsplit=1)[0]
    host = address.rsplit(":", 1)[0] if ":" in address else address
    return _is_loopback_host(host)


# A Zenoh usrpwd user name as it appears in the dictionary and the ACL subjects.
USERNAME = re.compile(r"[A-Za-z0-9_.@\-]{1,64}")


class _Section(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    pass


class Limits(_Section, frozen=True):
    #: Specific thrust the planner may use, N/kg (capped by the vehicle profile).
    u_max: float = 16.0
    #: Per-axis bound on the horizontal velocity (north, east), m/s.
    v_max: float = 10.0
    #: Climb speed bound, m/s (PX4's MPC_Z_VEL_MAX_UP).
    v_max_up: float = 3.0
    #: Descent speed bound, m/s (PX4's MPC_Z_VEL_MAX_DN).
    v_max_down: float = 1.5
    #: Lower bound on the upward thrust, N/kg, so the rotors never idle; 0 disables.
    min_thrust_up: float = 0.0

    def __post_init__(self) -> None:
        _finite(("u_max", self.u_max), ("v_max", self.v_max), ("min_thrust_up", self.min_thrust_up))
        for key in ("v_max_up", "v_max_down"):
            value = getattr(self, key)
            _require(
                math.isfinite(value) and MIN_SPEED_M_S <= value <= 40.0,
                key,
                f"must be in [{MIN_SPEED_M_S:g}, 40] m/s",
            )
        _require(self.u_max > G, "u_max", f"must be > {G} (the vehicle could not hover)")
        _require(self.u_max <= 60.0, "u_max", "must be <= 60 N/kg (no multicopter has that)")
        _require(self.v_max >= MIN_SPEED_M_S, "v_max", f"must be >= {MIN_SPEED_M_S:g} m/s")
        _require(self.v_max <= 40.0, "v_max", "must be <= 40 m/s")
        _require(0.0 <= self.min_thrust_up < G, "min_thrust_up", f"must be in [0, {G})")


class Planner(_Section, frozen=True):
    switching_points: int = 3
    time_limit_s: float = 60.0
    passage_speed_target: float = 0.84
    max_replans: int = 6
    speed_cap: bool = True
    smoothing: bool = False
    thrust_fraction: float = 0.8
    tilt_margin_deg: float = 10.0

    def __post_init__(self) -> None:
        _require(
            math.isfinite(self.thrust_fraction) and 0.3 <= self.thrust_fraction <= 1.0,
            "thrust_fraction",
            "must be in [0.3, 1] (of the vehicle profile's maximum specific thrust)",
        )
        _require(
            math.isfinite(self.passage_speed_target) and 0.5 <= self.passage_speed_target <= 1.0,
            "passage_speed_target",
            "must be in [0.5, 1] (of the camera's v_blur)",
        )
        _require(0 <= self.max_replans <= 10, "max_replans", "must be in [0, 10]")
        _require(
            math.isfinite(self.tilt_margin_deg) and 0.0 <= self.tilt_margin_deg < 90.0,
            "tilt_margin_deg",
            "must be in [0, 90) deg (below the vehicle profile's tilt limit)",
        )
        _require(1 <= self.switching_points <= 16, "switching_points", "must be in [1, 16]")
        _finite(("time_limit_s", self.time_limit_s))
        _require(0.0 < self.time_limit_s <= 3600.0, "time_limit_s", "must be in (0, 3600] s")


class Survey(_Section, frozen=True):
    max_area_m2: float = 4.0e6
    overlap_front: float = 0.75
    overlap_side: float = 0.65
    max_blur_px: float = 1.0
    camera: str = "dji-mavic3e-wide"

    def __post_init__(self) -> None:
        _finite(("max_area_m2", self.max_area_m2), ("max_blur_px", self.max_blur_px))
        _require(self.max_area_m2 > 0.0, "max_area_m2", "must be > 0 m^2")
        _require(0.0 <= self.overlap_front <= 0.95, "overlap_front", "must be in [0, 0.95]")
        _require(0.0 <= self.overlap_side <= 0.95, "overlap_side", "must be in [0, 0.95]")
        _require(self.max_blur_px > 0.0, "max_blur_px", "must be > 0 px")
        _require(bool(self.camera), "camera", "must name a camera")


class Geofence(_Section, frozen=True):
    max_altitude_m: float = 120.0
    min_altitude_m: float = 5.0
    max_distance_m: float = 2000.0

    def __post_init__(self) -> None:
        _finite(
            ("max_altitude_m", self.max_altitude_m),
            ("min_altitude_m", self.min_altitude_m),
            ("max_distance_m", self.max_distance_m),
        )
        _require(self.max_altitude_m > 0.0, "max_altitude_m", "must be > 0 m")
        _require(
            0.0 < self.min_altitude_m < self.max_altitude_m,
            "min_altitude_m",
            "must be > 0 m and below max_altitude_m",
        )
        _require(self.max_distance_m > 0.0, "max_distance_m", "must be > 0 m")


class Vehicle(_Section, frozen=True):
    profile: str = "px4-sih-quadx"
    connection_url: str = "udpin://127.0.0.1:14540"
    connect_timeout_s: float = 30.0
    health_timeout_s: float = 60.0
    command_timeout_s: float = 10.0
    takeoff_altitude_m: float = 10.0
    takeoff_timeout_s: float = 40.0
    setpoint_rate_hz: float = 50.0
    offboard_preroll_s: float = 1.2
    telemetry_timeout_s: float = 0.4
    max_tracking_error_m: float = 8.0
    allow_remote_mavlink: bool = False

    def __post_init__(self) -> None:
        _require(
            bool(self.profile),
            "profile",
            "must name a profile of the vehicle library (vehicles.toml)",
        )
        _require(
            re.match(r"^(udpin|udpout|udp|tcpin|tcpout|tcp|serial)://", self.connection_url)
            is not None,
            "connection_url",
            "must be a MAVSDK URL (udpin://, tcpout://, serial://...)",
        )
        # Whoever can send MAVLink to this URL can command the aircraft: off the machine only
        # when someone said so in the config.
        _require(
            self.allow_remote_mavlink or mavlink_url_is_local(self.connection_url),
            "connection_url",
            f"{self.connection_url!r} is reachable from other machines (not loopback or a "
            "serial port); use udpin://127.0.0.1:PORT or serial://..., or set "
            "vehicle.allow_remote_mavlink = true",
        )
        for key in (
            "connect_timeout_s",
            "health_timeout_s",
            "command_timeout_s",
            "takeoff_altitude_m",
            "takeoff_timeout_s",
            "setpoint_rate_hz",
            "offboard_preroll_s",
            "telemetry_timeout_s",
            "max_tracking_error_m",
        ):
            value = getattr(self, key)
            _require(math.isfinite(value) and value > 0.0, key, "must be a finite number > 0")
        _require(
            10.0 <= self.setpoint_rate_hz <= 100.0,
            "setpoint_rate_hz",
            "must be in [10, 100] Hz (PX4 needs > 2 Hz; MAVLink links saturate above 100)",
        )
        _require(
            self.offboard_preroll_s > 1.0,
            "offboard_preroll_s",
            "must be > 1 s (PX4 refuses OFFBOARD without a second of setpoints)",
        )
        _require(
            self.telemetry_timeout_s <= 1.0,
            "telemetry_timeout_s",
            "must be <= 1 s (PX4 fails safe after 1 s without setpoints)",
        )


class Camera(TriggerRules, _Section, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """``[camera]``: the backend, and the trigger's settings (:class:`TriggerRules`, whose
    names, defaults and ranges are this section's too)."""

    backend: Literal["mavlink-autopilot", "mavlink-camera", "none"] = "mavlink-autopilot"
    component_id: int = 100

    def __post_init__(self) -> None:
        super().__post_init__()
        _require(1 <= self.component_id <= 255, "component_id", "must be in [1, 255]")


class Battery(_Section, frozen=True):
    min_percent: float = 40.0
    endurance_s: float = 1500.0
    reserve_percent: float = 25.0
    abort_percent: float = 20.0

    def __post_init__(self) -> None:
        for key in ("min_percent", "reserve_percent", "abort_percent"):
            value = getattr(self, key)
            _require(math.isfinite(value) and 0.0 <= value <= 100.0, key, "must be in [0, 100] %")
        _finite(("endurance_s", self.endurance_s))
        _require(self.endurance_s > 0.0, "endurance_s", "must be > 0 s")


class Mission(_Section, frozen=True):
    end_action: Literal["hold", "land", "rtl"] = "land"
    shutdown_action: Literal["hold", "land", "rtl"] = "hold"


class Record(_Section, frozen=True):
    directory: str = "/var/lib/onboard/recordings"
    flush_interval_s: float = 0.5
    chunk_size: int = 262144
    on_error: Literal["abort", "continue"] = "continue"

    def __post_init__(self) -> None:
        _require(bool(self.directory), "directory", "must not be empty")
        _finite(("flush_interval_s", self.flush_interval_s))
        _require(
            0.0 < self.flush_interval_s <= 1.0,
            "flush_interval_s",
            "must be in (0, 1] s (a power cut may lose at most a second)",
        )
        _require(
            4096 <= self.chunk_size <= 64 * 1024 * 1024,
            "chunk_size",
            "must be in [4096, 67108864] bytes",
        )


class Zenoh(_Section, frozen=True):
    mode: Literal["peer", "client"] = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    multicast_scouting: bool = False
    max_request_bytes: int = 1048576
    access_control: bool = False
    dictionary_file: str = "/etc/onboard/zenoh-users.txt"
    credentials_file: str = ""
    operators: tuple[str, ...] = ()
    observers: tuple[str, ...] = ("*",)
    allow_unauthenticated_remote: bool = False

    def __post_init__(self) -> None:
        for key in ("connect", "listen"):
            for endpoint in getattr(self, key):
                _require(
                    re.match(r"^(tcp|udp|tls|quic|unixsock-stream|ws)/", endpoint) is not None,
                    key,
                    f"{endpoint!r} is not a Zenoh endpoint (tcp/HOST:PORT, tls/..., udp/...)",
                )
        _require(
            1024 <= self.max_request_bytes <= 64 * 1024 * 1024,
            "max_request_bytes",
            "must be in [1024, 67108864] bytes",
        )
        for key in ("dictionary_file", "credentials_file"):
            path = getattr(self, key)
            _require(
                path == "" or Path(path).is_absolute(),
                key,
                f"{path!r} must be an absolute path (e.g. under /etc/onboard/)",
            )
        for key in ("operators", "observers"):
            names = getattr(self, key)
            for name in names:
                _require(
                    USERNAME.fullmatch(name) is not None or (key == "observers" and name == "*"),
                    key,
                    f"{name!r} is not a user name (1-64 letters, digits, '_', '.', '@', '-')"
                    + ("; list operators by name, '*' is for observers" if name == "*" else ""),
                )
            _require(len(set(names)) == len(names), key, "lists a user twice")
        _require(
            "*" not in self.observers or len(self.observers) == 1,
            "observers",
            "'*' (every authenticated user) must be the only entry",
        )
        if self.access_control:
            _require(
                bool(self.dictionary_file),
                "dictionary_file",
                "must name the file of authorised users when access_control is on",
            )
            _require(
                bool(self.operators),
                "operators",
                "must name at least one user when access_control is on (nobody could fly)",
            )
        else:
            # Anyone who can reach an open session can fly the drone: only on loopback, or
            # when someone wrote down that they meant it.
            remote = [e for e in (*self.listen, *self.connect) if not zenoh_endpoint_is_local(e)]
            _require(
                self.allow_unauthenticated_remote or not (remote or self.multicast_scouting),
                "access_control",
                "is off but the session is reachable from other machines ("
                + (", ".join(remote) if remote else "multicast scouting")
                + "); turn access_control on, or set "
                "zenoh.allow_unauthenticated_remote = true",
            )


class Live(_Section, frozen=True):
    """The Foxglove live view (``onboard.record.live``): off unless asked for."""

    enabled: bool = False
    host: str = "127.0.0.1"
    port: int = 8765

    @property
    def loopback_only(self) -> bool:
        """True when no other machine can reach the live view."""
        return _is_loopback_host(self.host)

    def __post_init__(self) -> None:
        _require(bool(self.host.strip()), "host", "must not be empty (127.0.0.1 for loopback)")
        _require(1 <= self.port <= 65535, "port", "must be in [1, 65535]")


class Config(_Section, frozen=True):
    vehicle_id: str = "drone1"
    limits: Limits = Limits()
    planner: Planner = Planner()
    survey: Survey = Survey()
    geofence: Geofence = Geofence()
    vehicle: Vehicle = Vehicle()
    camera: Camera = Camera()
    battery: Battery = Battery()
    mission: Mission = Mission()
    record: Record = Record()
    zenoh: Zenoh = Zenoh()
    live: Live = Live()

    def __post_init__(self) -> None:
        _require(
            re.fullmatch(r"[A-Za-z0-9_\-]{1,64}", self.vehicle_id) is not None,
            "vehicle_id",
            "must be 1-64 letters, digits, '_' or '-' (it is a Zenoh key segment)",
        )


def _format_error(error: msgspec.ValidationError) -> str:
    """Turn msgspec's ``message - at `$.a.b``` into ``a.b.key: message``."""
    problem = field_problem(error)
    if problem.kind == "unknown_field":
        return f"{problem.field}: unknown key"
    inner = re.match(r"^(?P<key>[A-Za-z_][A-Za-z0-9_]*): (?P<rest>.*)$", problem.message, re.S)
    if inner:  # raised by a section's __post_init__, which names its own key
        return f"{join_path(problem.at, inner.group('key'))}: {inner.group('rest')}"
    return f"{problem.at or '(top level)'}: {problem.message}"


def _merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def config_from_dict(data: dict[str, Any]) -> Config:
    try:
        return msgspec.convert(data, Config)
    except msgspec.ValidationError as error:
        raise ConfigError(_format_error(error)) from None


def read_toml(path: Path | Traversable, what: str = "config file") -> dict[str, Any]:
    """A TOML file as a dict; a missing or malformed file is a ConfigError naming it."""
    try:
        with path.open("rb") as handle:
            data: dict[str, Any] = tomllib.load(handle)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {what}") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML ({error})") from None
    except UnicodeDecodeError as error:  # tomllib decodes UTF-8 itself: a binary file
        raise ConfigError(f"{path}: not valid TOML (not UTF-8 at byte {error.start})") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: a directory, not a {what}") from None
    return data


def read_library(
    path: Path | Traversable, what: str, entry: str, keys: str
) -> dict[str, dict[str, Any]]:
    """A library file (cameras, vehicle profiles): one TOML table ``[name]`` per ``entry``."""
    tables: dict[str, dict[str, Any]] = {}
    for name, table in read_toml(path, what).items():
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: {name}: must be a table [{name}] of {keys}")
        tables[name] = table
    if not tables:
        raise ConfigError(f"{path}: defines no {entry}")
    return tables


def _check_vehicle(config: Config) -> Config:
    """The profile exists and the configured limits are no heavier than it allows."""
    from onboard.vehicles import check_against_profile, vehicle_profile

    check_against_profile(config, vehicle_profile(config))
    return config


def load_config(path: str | Path | None = None) -> Config:
    """The defaults, with the user file at ``path`` merged over them.

    Also checks ``vehicle.profile`` against the vehicle library (resources/vehicles.toml).
    """
    base = read_toml(DEFAULT_CONFIG_PATH)
    if path is None:
        return _check_vehicle(config_from_dict(base))
    user = read_toml(Path(path))
    try:
        return _check_vehicle(config_from_dict(_merge(base, user)))
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}") from None
