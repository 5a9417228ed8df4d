"""A ``zenoh.Config`` from the daemon's config, and nothing home-made on top of it.

Every setting goes through ``Config.insert_json5`` with the key paths of Zenoh's own
configuration file, so access control (``access_control``), authentication
(``transport/auth/usrpwd``) and TLS (``transport/link/tls``) can be added later as plain
Zenoh settings in ``extra`` without touching this module's callers.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import zenoh

from onboard.config import Zenoh as ZenohSettings

Mode = Literal["peer", "client"]


def _insert(config: zenoh.Config, key: str, value: Any) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except Exception as error:  # zenoh raises ZError; name the key so the config is fixable
        raise ValueError(f"zenoh config {key}: {error}") from None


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
    config = zenoh.Config()
    _insert(config, "mode", mode)
    _insert(config, "connect/endpoints", list(connect))
    _insert(config, "listen/endpoints", list(listen))
    _insert(config, "scouting/multicast/enabled", bool(multicast_scouting))
    for key, value in (extra or {}).items():
        _insert(config, key, value)
    return config


def daemon_config(
    settings: ZenohSettings, *, extra: Mapping[str, Any] | None = None
) -> zenoh.Config:
    """The daemon's session, from ``[zenoh]`` in onboard.toml."""
    return make_config(
        mode=settings.mode,
        connect=settings.connect,
        listen=settings.listen,
        multicast_scouting=settings.multicast_scouting,
        extra=extra,
    )


def ground_config(
    connect: Sequence[str],
    *,
    mode: Mode = "client",
    extra: Mapping[str, Any] | None = None,
) -> zenoh.Config:
    """A ground station's session: it connects to the drone (or a router), listens nowhere.

    Client mode fails at once when nothing answers at ``connect`` (a clear error for the
    CLI) instead of retrying in the background as a peer would.
    """
    return make_config(mode=mode, connect=connect, listen=(), extra=extra)
