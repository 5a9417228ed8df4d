"""A ``zenoh.Config`` from the daemon's config, and nothing home-made on top of it.

Every setting goes through ``Config.insert_json5`` with the key paths of Zenoh's own
configuration file. Authentication is Zenoh's ``transport/auth/usrpwd`` and authorisation
its ``access_control`` lists: Zenoh refuses the session or drops the message itself, so no
query from an unauthorised station ever reaches our callbacks. What this module adds is
checking the files first, so a missing, empty or world-readable secret is a clear error at
start-up rather than a drone that silently runs without authentication (Zenoh turns usrpwd
off when the dictionary is empty).

Semantics measured with eclipse-zenoh 1.10 on loopback (see tests/test_access_control.py):
a session without credentials, with an unknown user or a wrong password is refused while
it opens (``zenoh.open`` raises at once in client mode); an authenticated user outside
``operators`` gets an empty reply stream at once from a survey/command query (no timeout)
and the handler never runs.

The admin space (``@/<zid>/**``: the session's zid, whether it is a peer, its links'
addresses and interfaces) is off for the daemon's session, read and write, whatever Zenoh's
default: ``adminspace/enabled`` false and ``adminspace/permissions`` read and write false
(Zenoh 1.x config keys; 1.10 defaults to enabled false, read true). Measured with 1.10:
enabled, it answers ``@/<daemon zid>/**`` from any session. A station's ``@/**`` query
still returns its *own* session's admin space (its transport to the drone: the drone's zid
and the link's addresses); that never leaves the station and no drone setting governs it.
"""

from __future__ import annotations

import json
import os
import stat
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import zenoh

from onboard.comms.keys import ALL_ALIVE, Keys
from onboard.config import USERNAME, ConfigError
from onboard.config import Zenoh as ZenohSettings

Mode = Literal["peer", "client"]

#: The daemon's admin space: closed, whatever a Zenoh release's default is.
ADMIN_SPACE_CLOSED: dict[str, Any] = {
    "adminspace/enabled": False,
    "adminspace/permissions": {"read": False, "write": False},
}

#: Shortest password accepted. usrpwd answers a nonce with an HMAC of the password, so a
#: recorded handshake allows an offline guess: a short password is no password.
MIN_PASSWORD_LENGTH = 16


def _insert(config: zenoh.Config, key: str, value: Any) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except Exception as error:  # zenoh raises ZError; name the key so the config is fixable
        raise ValueError(f"zenoh config {key}: {error}") from None


# ---- secret files -------------------------------------------------------------------------


def read_secret_file(path: str | Path, key: str) -> str:
    """The text of a file holding passwords, refused unless only owner and group can read it.

    ``key`` is the config key that named the file, so the error says what to fix.
    """
    path = Path(path)
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise ConfigError(
            f"{key}: {path} does not exist (create it with `onboard credentials add USER`)"
        ) from None
    except OSError as error:
        raise ConfigError(f"{key}: {path}: {error.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        raise ConfigError(f"{key}: {path} is not a regular file")
    if info.st_mode & 0o007:
        mode = stat.S_IMODE(info.st_mode)
        raise ConfigError(
            f"{key}: {path} is accessible to other users (mode {mode:04o}); run: chmod o-rwx {path}"
        )
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(f"{key}: cannot read {path}: {error}") from None


def _parse_entry(line: str, where: str, key: str) -> tuple[str, str]:
    """One ``user:password`` line, with the stricter rules that keep Zenoh's reading unambiguous.

    Zenoh trims spaces around both halves, splits at the first ``:`` and lets a repeated
    user silently replace the earlier line; we refuse all of those instead of guessing.
    """
    user, sep, password = line.partition(":")
    if not sep:
        raise ConfigError(f"{key}: {where}: expected user:password")
    if USERNAME.fullmatch(user) is None:
        raise ConfigError(
            f"{key}: {where}: user {user!r} must be 1-64 letters, digits, '_', '.', '@', '-'"
        )
    if password != password.strip() or any(c.isspace() for c in password):
        raise ConfigError(f"{key}: {where}: the password of {user!r} contains white space")
    if len(password) < MIN_PASSWORD_LENGTH:
        raise ConfigError(
            f"{key}: {where}: the password of {user!r} is shorter than {MIN_PASSWORD_LENGTH} "
            "characters (generate one with `onboard credentials add`)"
        )
    return user, password


def parse_dictionary(
    text: str, *, source: str = "dictionary", key: str = "dictionary"
) -> dict[str, str]:
    """Zenoh's usrpwd dictionary, ``user:password`` per line; blank lines are allowed."""
    entries: dict[str, str] = {}
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.rstrip("\r")
        if not line.strip():
            continue
        where = f"{source} line {number}"
        if line.lstrip().startswith("#"):
            raise ConfigError(f"{key}: {where}: Zenoh does not allow comments in this file")
        user, password = _parse_entry(line, where, key)
        if user in entries:
            raise ConfigError(f"{key}: {where}: user {user!r} is listed twice")
        entries[user] = password
    if not entries:
        # Zenoh switches usrpwd off when the dictionary is empty: everyone would get in.
        raise ConfigError(f"{key}: {source} lists no users")
    return entries


def read_dictionary(path: str | Path, key: str = "zenoh.dictionary_file") -> dict[str, str]:
    return parse_dictionary(read_secret_file(path, key), source=str(path), key=key)


@dataclass(frozen=True)
class Credentials:
    """A user and password for Zenoh's usrpwd; the password never appears in a repr or log."""

    user: str
    password: str = field(repr=False)

    def __post_init__(self) -> None:
        _parse_entry(f"{self.user}:{self.password}", "user/password", "credentials")

    @classmethod
    def from_file(cls, path: str | Path, key: str = "credentials") -> Credentials:
        """A one-line ``user:password`` file (what `onboard credentials add --out` writes)."""
        text = read_secret_file(path, key)
        lines = [line.rstrip("\r") for line in text.splitlines() if line.strip()]
        if len(lines) != 1:
            raise ConfigError(f"{key}: {path} must hold exactly one user:password line")
        user, password = _parse_entry(lines[0], str(path), key)
        return cls(user, password)

    def usrpwd(self) -> dict[str, str]:
        """The value of Zenoh's ``transport/auth/usrpwd`` for a session that logs in."""
        return {"user": self.user, "password": self.password}


# ---- access control -----------------------------------------------------------------------


def _allow(rule_id: str, messages: list[str], flow: str, key_exprs: list[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "messages": messages,
        "flows": [flow],
        "permission": "allow",
        "key_exprs": key_exprs,
    }


def acl_rules(
    vehicle_id: str, operators: Sequence[str], observers: Sequence[str]
) -> dict[str, Any]:
    """Zenoh's ``access_control`` object: deny everything but what each role needs.

    Rules are written for the daemon's own session, so each flow is one direction only:
    queries come in and replies go out on survey/command (operators), subscriptions come in
    and samples go out on status/telemetry/events (observers and operators). Declaring the
    queryables towards operators is what lets a *peer*-mode station route its queries (a
    client-mode one sends them upstream anyway). Keys are exact: Zenoh does not apply a rule
    to a message whose key is wider than the rule's, so a station subscribing to
    ``onboard/**`` is refused; subscribe to the vehicle's own keys.
    """
    keys = Keys(vehicle_id)
    control = [keys.survey, keys.command]
    streams = [keys.status, keys.telemetry, keys.events]
    rules = [
        _allow("query survey and command", ["query"], "ingress", control),
        _allow("reply on survey and command", ["reply"], "egress", control),
        _allow("announce survey and command", ["declare_queryable"], "egress", control),
        _allow(
            "subscribe to status, telemetry, events", ["declare_subscriber"], "ingress", streams
        ),
        _allow("publish status, telemetry, events", ["put"], "egress", streams),
        _allow("announce liveliness", ["liveliness_token"], "egress", [keys.alive]),
        _allow(
            "ask for liveliness",
            ["liveliness_query", "declare_liveliness_subscriber"],
            "ingress",
            [ALL_ALIVE, keys.alive],
        ),
    ]
    fly = [rule["id"] for rule in rules[:3]]
    watch = [rule["id"] for rule in rules[3:]]
    operators_subject = {"id": "operators", "usernames": sorted(operators)}
    if "*" in observers:
        observers_subject: dict[str, Any] = {"id": "observers"}  # no usernames: everyone
    else:
        observers_subject = {"id": "observers", "usernames": sorted({*observers, *operators})}
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [operators_subject, observers_subject],
        "policies": [
            {"id": "operators fly", "rules": fly, "subjects": ["operators"]},
            {"id": "observers watch", "rules": watch, "subjects": ["observers"]},
        ],
    }


def access_control_extra(settings: ZenohSettings, vehicle_id: str) -> dict[str, Any]:
    """Zenoh config entries for ``[zenoh]`` with access control on; ``{}`` when it is off.

    Reads and checks the secret files now: every operator and named observer must be in the
    dictionary (a name that is not could never log in, which is a typo, not a policy).
    """
    if not settings.access_control:
        return {}
    users = read_dictionary(settings.dictionary_file)
    for key in ("operators", "observers"):
        missing = [name for name in getattr(settings, key) if name != "*" and name not in users]
        if missing:
            raise ConfigError(
                f"zenoh.{key}: {', '.join(map(repr, missing))} not in "
                f"{settings.dictionary_file}, so could never connect"
            )
    usrpwd: dict[str, str] = {"dictionary_file": settings.dictionary_file}
    if settings.credentials_file:
        usrpwd |= Credentials.from_file(
            settings.credentials_file, "zenoh.credentials_file"
        ).usrpwd()
    return {
        "transport/auth/usrpwd": usrpwd,
        "access_control": acl_rules(vehicle_id, settings.operators, settings.observers),
    }


# ---- sessions -----------------------------------------------------------------------------


def make_config(
    *,
    mode: Mode = "peer",
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    multicast_scouting: bool = False,
    extra: Mapping[str, Any] | None = None,
) -> zenoh.Config:
    """A session config that talks only where it is told to.

    Multicast scouting is off unless asked for: a drone must not join whatever Zenoh network
    happens to share its Wi-Fi. ``extra`` maps Zenoh config key paths to JSON values and is
    applied last (``{"access_control": {...}, "transport/auth/usrpwd": {...}}``).
    """
    config: zenoh.Config = zenoh.Config()
    _insert(config, "mode", mode)
    _insert(config, "connect/endpoints", list(connect))
    _insert(config, "listen/endpoints", list(listen))
    _insert(config, "scouting/multicast/enabled", bool(multicast_scouting))
    for key, value in (extra or {}).items():
        _insert(config, key, value)
    return config


def daemon_config(
    settings: ZenohSettings,
    *,
    vehicle_id: str | None = None,
    extra: Mapping[str, Any] | None = None,
) -> zenoh.Config:
    """The daemon's session, from ``[zenoh]`` in onboard.toml.

    With ``access_control`` on, ``vehicle_id`` is required (the ACL names the vehicle's
    keys) and the secret files are checked: ``ConfigError`` names the key to fix.
    """
    secured: dict[str, Any] = {}
    if settings.access_control:
        if vehicle_id is None:
            raise ValueError("daemon_config: access_control is on, so vehicle_id is required")
        secured = access_control_extra(settings, vehicle_id)
    return make_config(
        mode=settings.mode,
        connect=settings.connect,
        listen=settings.listen,
        multicast_scouting=settings.multicast_scouting,
        extra={**ADMIN_SPACE_CLOSED, **secured, **(extra or {})},
    )


def ground_config(
    connect: Sequence[str],
    *,
    mode: Mode = "client",
    extra: Mapping[str, Any] | None = None,
    credentials: Credentials | None = None,
) -> zenoh.Config:
    """A ground station's session: it connects to the drone (or a router), listens nowhere.

    Client mode fails at once when nothing answers at ``connect`` (a clear error for the
    CLI) instead of retrying in the background as a peer would. ``credentials`` log in to a
    drone running with access control on.
    """
    secured = {"transport/auth/usrpwd": credentials.usrpwd()} if credentials else {}
    return make_config(mode=mode, connect=connect, listen=(), extra={**secured, **(extra or {})})
