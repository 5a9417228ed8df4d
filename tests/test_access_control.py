"""Zenoh authentication and access control from the daemon's config, over real sessions.

The daemon's ``ZenohBus`` runs with Zenoh's usrpwd authentication and ACL on a free loopback
port; ground stations without credentials, with wrong ones, authenticated but not operators,
and operators try the API. Whatever is refused must leave the daemon's handlers untouched.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import time
from collections.abc import AsyncIterator
from pathlib import Path

import msgspec
import pytest
import zenoh
from waiting import wait_for

from onboard.commands import credentials as credentials_command
from onboard.commands.credentials import add_user, remove_user, write_credentials
from onboard.comms.client import GroundClient, NoReply
from onboard.comms.messages import Command, CommandReply, Status, SurveyReply
from onboard.comms.server import ZenohBus
from onboard.comms.zenoh_config import (
    Credentials,
    access_control_extra,
    acl_rules,
    daemon_config,
    ground_config,
    read_dictionary,
)
from onboard.config import (
    REPO_CONFIG_DIR,
    Config,
    ConfigError,
    config_from_dict,
    load_config,
)
from onboard.testing.ports import free_port

VEHICLE = "acldrone"
GOOD = {"area_ned": [[0, 0], [100, 0], [100, 80], [0, 80]], "altitude_m": 40.0}


class Daemon:
    """Records every request that reached the daemon's handlers."""

    def __init__(self) -> None:
        self.surveys: list[bytes] = []
        self.commands: list[Command] = []

    async def on_survey(self, payload: bytes) -> SurveyReply:
        self.surveys.append(payload)
        return SurveyReply.ok(f"m{len(self.surveys)}")

    async def on_command(self, command: Command) -> CommandReply:
        self.commands.append(command)
        status = Status(vehicle_id=VEHICLE, state="IDLE", time=time.time())
        return CommandReply(ok=True, command=command.command, status=status)


class Site:
    """A dictionary with an operator and a watcher, and the daemon's config built on it."""

    def __init__(self, directory: Path) -> None:
        self.dictionary = directory / "zenoh-users.txt"
        self.operator = add_user(self.dictionary, "ground1")
        self.watcher = add_user(self.dictionary, "watcher")
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"

    def config(self, **zenoh_settings: object) -> Config:
        settings: dict[str, object] = {
            "listen": [self.endpoint],
            "access_control": True,
            "dictionary_file": str(self.dictionary),
            "operators": ["ground1"],
            "observers": ["*"],
        }
        settings.update(zenoh_settings)
        return config_from_dict({"vehicle_id": VEHICLE, "zenoh": settings})

    def client(self, credentials: Credentials | None, **options: object) -> GroundClient:
        return GroundClient(
            [self.endpoint],
            vehicle_id=VEHICLE,
            credentials=credentials,
            **options,  # type: ignore[arg-type]
        )


@pytest.fixture
def site(tmp_path: Path) -> Site:
    return Site(tmp_path)


@pytest.fixture
def daemon() -> Daemon:
    return Daemon()


async def start_bus(config: Config, daemon: Daemon) -> ZenohBus:
    bus = ZenohBus.from_config(config, handler_timeout_s=1.0, status_period_s=0.2)
    bus.start(asyncio.get_running_loop(), daemon.on_survey, daemon.on_command)
    return bus


@pytest.fixture
async def bus(site: Site, daemon: Daemon) -> AsyncIterator[ZenohBus]:
    bus = await start_bus(site.config(), daemon)
    yield bus
    bus.close()


async def statuses_seen(client: GroundClient, bus: ZenohBus) -> list[Status]:
    """Statuses seen once one arrives (re-published until then), or [] after 1.5 s (refused)."""
    seen: list[Status] = []
    client.subscribe_status(seen.append)
    deadline = time.monotonic() + 1.5
    while not seen and time.monotonic() < deadline:
        bus.publish_status(Status(vehicle_id=VEHICLE, state="SURVEY", mission_id="m9", time=1.0))
        await asyncio.sleep(0.05)
    return seen


# ---- (1) no credentials, (4) wrong credentials: the session is refused ---------------------


@pytest.mark.usefixtures("bus")
async def test_a_station_without_credentials_is_refused(site: Site, daemon: Daemon) -> None:
    started = time.monotonic()
    with pytest.raises(NoReply, match="requires credentials"):
        site.client(None)
    assert time.monotonic() - started < 2.0  # refused at once, not after a timeout
    # a peer-mode station keeps retrying in the background: its queries find nobody
    with site.client(None, mode="peer", timeout_s=0.5) as peer, pytest.raises(NoReply):
        await peer.asubmit(GOOD)
    assert daemon.surveys == [] and daemon.commands == []


@pytest.mark.usefixtures("bus")
async def test_wrong_password_and_unknown_user_are_refused(site: Site, daemon: Daemon) -> None:
    wrong = Credentials("ground1", "x" * 32)
    with pytest.raises(NoReply, match="refused user 'ground1'"):
        site.client(wrong)
    with pytest.raises(NoReply, match="refused user 'intruder'"):
        site.client(Credentials("intruder", site.operator.password))
    assert daemon.surveys == [] and daemon.commands == []
    with site.client(site.operator) as operator:  # the same drone lets the right password in
        assert (await operator.acommand("status")).ok


# ---- (2) authenticated but not an operator ------------------------------------------------


async def test_an_observer_cannot_fly_but_can_watch(
    site: Site, daemon: Daemon, bus: ZenohBus
) -> None:
    with site.client(site.watcher, timeout_s=3.0) as watcher:
        started = time.monotonic()
        with pytest.raises(NoReply, match="operators"):
            await watcher.asubmit(GOOD)
        with pytest.raises(NoReply):
            await watcher.acommand("abort", "m1")
        with pytest.raises(NoReply):  # not even through the selector, by hand
            await watcher.acommand("status")
        assert time.monotonic() - started < 3.0  # Zenoh ends a denied query at once
        assert daemon.surveys == [] and daemon.commands == []
        seen = await statuses_seen(watcher, bus)
        assert [(s.state, s.mission_id) for s in seen[:1]] == [("SURVEY", "m9")]
        assert await asyncio.to_thread(watcher.vehicles, timeout_s=1.0) == [VEHICLE]


async def test_observers_can_be_restricted(site: Site, daemon: Daemon) -> None:
    bus = await start_bus(site.config(observers=[]), daemon)
    try:
        with site.client(site.watcher) as watcher:
            assert await statuses_seen(watcher, bus) == []
            assert await asyncio.to_thread(watcher.vehicles, timeout_s=0.5) == []
        with site.client(site.operator) as operator:  # operators always watch
            assert len(await statuses_seen(operator, bus)) >= 1
    finally:
        bus.close()


async def test_a_station_cannot_publish_as_the_drone(site: Site, bus: ZenohBus) -> None:
    """A watcher putting a fake status on the drone's key reaches no other station."""
    with site.client(site.operator) as operator, site.client(site.watcher) as watcher:
        seen: list[Status] = []
        operator.subscribe_status(seen.append)
        await statuses_seen(operator, bus)  # the operator's subscription is live
        fake = Status(vehicle_id=VEHICLE, state="IDLE", message="spoofed", time=2.0)
        watcher.session.put(bus.keys.status, msgspec.json.encode(fake))
        # A round trip on the watcher's link (after the put, in order) and a real status from
        # the drone after it: when that has arrived, so would have a forwarded fake.
        await asyncio.to_thread(watcher.vehicles, timeout_s=1.0)
        bus.publish_status(Status(vehicle_id=VEHICLE, state="IDLE", message="real", time=3.0))
        deadline = time.monotonic() + 3.0
        while "real" not in [s.message for s in seen]:
            assert time.monotonic() < deadline, "the real status never arrived"
            await asyncio.sleep(0.02)
        assert "real" in [s.message for s in seen]  # the check below could have failed
        assert [s.message for s in seen if s.message == "spoofed"] == []


def _admin_keys(session: zenoh.Session, selector: str) -> list[str]:
    return [str(r.ok.key_expr) for r in session.get(selector, timeout=2.0) if r.ok is not None]


async def _admin_space_seen(
    site: Site, bus: ZenohBus, mode: str, credentials: Credentials | None
) -> tuple[list[str], str]:
    """What a raw Zenoh session gets for ``@/**`` and for the daemon's own admin space; and
    the prefix of the station's own (local) admin space."""
    session = zenoh.open(ground_config([site.endpoint], mode=mode, credentials=credentials))
    try:
        daemon_zid = str(bus.session.zid())

        def linked() -> bool:  # the session connects in the background
            info = session.info
            return daemon_zid in {str(z) for z in (*info.routers_zid(), *info.peers_zid())}

        await wait_for(linked, 10.0, "the station's link to the drone")
        keys = [
            key
            for selector in ("@/**", f"@/{daemon_zid}/**")
            for key in await asyncio.to_thread(_admin_keys, session, selector)
        ]
        return keys, f"@/{session.zid()}/"
    finally:
        session.close()


@pytest.mark.parametrize("mode", ["client", "peer"])
async def test_an_observer_gets_nothing_from_the_daemons_admin_space(
    site: Site, bus: ZenohBus, mode: str
) -> None:
    keys, own = await _admin_space_seen(site, bus, mode, site.watcher)
    daemon_zid = str(bus.session.zid())
    assert [key for key in keys if key.startswith(f"@/{daemon_zid}")] == []
    # what @/** does return is the station's own session, answered locally
    assert all(key.startswith(own) for key in keys), keys


@pytest.mark.parametrize("opened", [False, True])
async def test_without_access_control_the_admin_space_is_closed_too(
    site: Site, daemon: Daemon, opened: bool
) -> None:
    """A daemon with access control off (the default config) answers no ``@/**`` either;
    opened on purpose it does, which shows the probe would see an open door."""
    extra = {"adminspace/enabled": True, "adminspace/permissions/read": True} if opened else {}
    config = daemon_config(site.config(access_control=False).zenoh, extra=extra)
    bus = ZenohBus(VEHICLE, config, status_period_s=0.0)
    bus.start(asyncio.get_running_loop(), daemon.on_survey, daemon.on_command)
    try:
        keys, _own = await _admin_space_seen(site, bus, "client", None)
        answered = [key for key in keys if key.startswith(f"@/{bus.session.zid()}")]
        assert bool(answered) == opened, keys
    finally:
        bus.close()


def test_the_daemons_admin_space_is_closed_in_its_zenoh_config(site: Site) -> None:
    for settings in (site.config().zenoh, config_from_dict({}).zenoh):
        config = daemon_config(settings, vehicle_id=VEHICLE)
        assert json.loads(config.get_json("adminspace")) == {
            "enabled": False,
            "permissions": {"read": False, "write": False},
        }


# ---- (3) an operator succeeds -------------------------------------------------------------


async def test_an_operator_flies(site: Site, daemon: Daemon, bus: ZenohBus) -> None:
    with site.client(site.operator, timeout_s=3.0) as operator:
        reply = await operator.asubmit(GOOD)
        assert reply == SurveyReply(accepted=True, mission_id="m1")
        assert msgspec.json.decode(daemon.surveys[0]) == GOOD
        command = await operator.acommand("abort", "m1")
        assert command.ok and daemon.commands == [Command(command="abort", mission_id="m1")]
        assert len(await statuses_seen(operator, bus)) >= 1


async def test_an_operator_in_peer_mode_flies(site: Site, daemon: Daemon, bus: ZenohBus) -> None:
    """A peer routes queries only to queryables declared to it: the ACL lets that through."""
    with site.client(site.operator, mode="peer", timeout_s=3.0) as operator:
        deadline = time.monotonic() + 5.0  # peers connect in the background
        while await asyncio.to_thread(operator.vehicles, timeout_s=0.3) != [VEHICLE]:
            assert time.monotonic() < deadline, "the peer never saw the drone"
        assert (await operator.asubmit(GOOD)).accepted
    assert len(daemon.surveys) == 1


async def test_credentials_from_the_files_the_command_writes(
    site: Site, tmp_path: Path, daemon: Daemon, bus: ZenohBus
) -> None:
    path = tmp_path / "ground1.credentials"
    write_credentials(path, site.operator)
    assert os.stat(path).st_mode & 0o777 == 0o600
    with pytest.raises(ConfigError, match="exists"):
        write_credentials(path, site.operator)
    with site.client(Credentials.from_file(path)) as operator:
        assert (await operator.acommand("status")).ok


# ---- the daemon's config: files checked before Zenoh sees them ---------------------------


def test_acl_denies_by_default_and_names_the_vehicle_keys() -> None:
    acl = acl_rules("d7", ["alice"], ["bob"])
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {rule["id"]: rule for rule in acl["rules"]}
    assert rules["query survey and command"]["key_exprs"] == [
        "onboard/d7/survey",
        "onboard/d7/command",
    ]
    assert rules["query survey and command"]["flows"] == ["ingress"]
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["operators"]["usernames"] == ["alice"]
    assert subjects["observers"]["usernames"] == ["alice", "bob"]  # operators watch too
    assert "usernames" not in acl_rules("d7", ["alice"], ["*"])["subjects"][1]
    # Zenoh itself accepts the whole object
    config = zenoh.Config()
    config.insert_json5("access_control", msgspec.json.encode(acl).decode())


def test_missing_dictionary_is_a_clear_error(site: Site) -> None:
    config = site.config(dictionary_file=str(site.dictionary.parent / "absent.txt"))
    with pytest.raises(ConfigError, match=r"^zenoh\.dictionary_file: .*absent\.txt does not exist"):
        ZenohBus.from_config(config)


def test_world_readable_dictionary_is_refused(site: Site) -> None:
    os.chmod(site.dictionary, 0o644)
    with pytest.raises(ConfigError, match=r"zenoh\.dictionary_file: .* other users \(mode 0644\)"):
        daemon_config(site.config().zenoh, vehicle_id=VEHICLE)
    os.chmod(site.dictionary, 0o640)  # group onboard may read it
    assert "access_control" in access_control_extra(site.config().zenoh, VEHICLE)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "lists no users"),  # Zenoh would turn authentication off
        ("\n\n", "lists no users"),
        ("# operators\nground1:" + "p" * 20 + "\n", "line 1: Zenoh does not allow comments"),
        ("ground1\n", "line 1: expected user:password"),
        ("ground1:short\n", "line 1: the password of 'ground1' is shorter than 16"),
        ("ground1: " + "p" * 20 + "\n", "line 1: the password of 'ground1' contains white space"),
        ("a b:" + "p" * 20 + "\n", "line 1: user 'a b' must be"),
        (
            "ground1:" + "p" * 20 + "\nground1:" + "q" * 20 + "\n",
            "line 2: user 'ground1' is listed twice",
        ),
    ],
)
def test_malformed_dictionary_is_refused(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "users.txt"
    path.write_text(text)
    os.chmod(path, 0o600)
    with pytest.raises(ConfigError, match=r"^zenoh\.dictionary_file: ") as raised:
        read_dictionary(path)
    assert message in str(raised.value)


def test_operators_must_be_in_the_dictionary(site: Site) -> None:
    with pytest.raises(ConfigError, match=r"^zenoh\.operators: 'gorund1' not in .*could never"):
        access_control_extra(site.config(operators=["gorund1"]).zenoh, VEHICLE)
    with pytest.raises(ConfigError, match=r"^zenoh\.observers: 'eve' not in"):
        access_control_extra(site.config(observers=["eve"]).zenoh, VEHICLE)


def test_daemon_credentials_file(site: Site, tmp_path: Path) -> None:
    own = tmp_path / "daemon.credentials"
    write_credentials(own, Credentials("drone1", "d" * 24))
    extra = access_control_extra(site.config(credentials_file=str(own)).zenoh, VEHICLE)
    assert extra["transport/auth/usrpwd"] == {
        "dictionary_file": str(site.dictionary),
        "user": "drone1",
        "password": "d" * 24,
    }
    own.write_text("drone1:" + "d" * 24 + "\nother:" + "e" * 24 + "\n")
    with pytest.raises(ConfigError, match=r"^zenoh\.credentials_file: .*exactly one"):
        access_control_extra(site.config(credentials_file=str(own)).zenoh, VEHICLE)
    assert "d" * 24 not in repr(Credentials("drone1", "d" * 24))  # never in a log line


@pytest.mark.parametrize(
    ("zenoh_settings", "message"),
    [
        ({"access_control": True, "operators": []}, "zenoh.operators: must name at least one user"),
        ({"operators": ["*"]}, "zenoh.operators: '*' is not a user name"),
        ({"operators": ["ground 1"]}, "zenoh.operators: 'ground 1' is not a user name"),
        ({"observers": ["*", "bob"]}, "zenoh.observers: '*' (every authenticated user) must be"),
        ({"operators": ["a", "a"]}, "zenoh.operators: lists a user twice"),
        (
            {"dictionary_file": "users.txt"},
            "zenoh.dictionary_file: 'users.txt' must be an absolute",
        ),
        (
            {"listen": ["tcp/0.0.0.0:7447"]},
            "zenoh.access_control: is off but the session is reachable from other machines (tcp/0.0.0.0:7447)",
        ),
        ({"connect": ["tcp/192.168.1.10:7447"]}, "zenoh.access_control: is off but"),
        (
            {"multicast_scouting": True},
            "zenoh.access_control: is off but the session is reachable from other machines (multicast scouting)",
        ),
    ],
)
def test_bad_access_settings_are_refused(zenoh_settings: dict, message: str) -> None:
    with pytest.raises(ConfigError) as raised:
        config_from_dict({"zenoh": zenoh_settings})
    assert str(raised.value).startswith(message)


def test_open_remote_sessions_only_when_asked() -> None:
    for listen in (
        ["tcp/127.0.0.1:7447"],
        ["tcp/[::1]:7447"],
        ["tcp/localhost:7447"],
        ["unixsock-stream//run/onboard/zenoh.sock"],
    ):
        assert config_from_dict({"zenoh": {"listen": listen}}).zenoh.listen == tuple(listen)
    settings = {"listen": ["tcp/0.0.0.0:7447"], "allow_unauthenticated_remote": True}
    assert config_from_dict({"zenoh": settings}).zenoh.allow_unauthenticated_remote


# ---- MAVLink listens only where the config says --------------------------------------------


@pytest.mark.parametrize(
    "url",
    [
        "udpin://0.0.0.0:14540",
        "udp://:14540",
        "udpin://192.168.1.5:14540",
        "tcpout://10.41.10.2:5760",
        "tcpin://0.0.0.0:5760",
        "udpin://[::]:14540",
        "udpout://px4.local:14580",
    ],
)
def test_remote_mavlink_needs_explicit_consent(url: str) -> None:
    with pytest.raises(ConfigError) as raised:
        config_from_dict({"vehicle": {"connection_url": url}})
    assert str(raised.value).startswith(f"vehicle.connection_url: {url!r} is reachable from other")
    assert "allow_remote_mavlink" in str(raised.value)
    allowed = config_from_dict({"vehicle": {"connection_url": url, "allow_remote_mavlink": True}})
    assert allowed.vehicle.connection_url == url


@pytest.mark.parametrize(
    "url",
    [
        "udpin://127.0.0.1:14540",
        "udpin://127.0.0.53:14540",
        "udpin://[::1]:14540",
        "udpin://localhost:14540",
        "serial:///dev/ttyTHS1:921600",
        "serial:///dev/ttyACM0",
    ],
)
def test_loopback_and_serial_mavlink_are_fine(url: str) -> None:
    assert config_from_dict({"vehicle": {"connection_url": url}}).vehicle.connection_url == url


# ---- the shipped configs ----------------------------------------------------------------


def test_default_config_is_local_and_open() -> None:
    """The demo's config: access control off, and therefore loopback only."""
    config = load_config()
    assert not config.zenoh.access_control
    assert config.zenoh.listen == ("tcp/127.0.0.1:7447",)
    assert config.vehicle.connection_url.startswith("udpin://127.0.0.1:")


def test_example_drone_config_ships_with_access_control_on(tmp_path: Path) -> None:
    example = REPO_CONFIG_DIR / "onboard.example.toml"
    config = load_config(example)
    assert config.zenoh.access_control and config.zenoh.operators == ("ground1",)
    assert config.zenoh.listen == ("tcp/0.0.0.0:7447",)
    assert config.vehicle.connection_url.startswith("serial://")
    assert not config.vehicle.allow_remote_mavlink
    # the same file with its dictionary moved to a temporary directory starts a session
    dictionary = tmp_path / "zenoh-users.txt"
    add_user(dictionary, "ground1")
    text = example.read_text().replace("/etc/onboard/zenoh-users.txt", str(dictionary))
    text = text.replace("tcp/0.0.0.0:7447", f"tcp/127.0.0.1:{free_port()}")
    moved = tmp_path / "onboard.toml"
    moved.write_text(text)
    config = load_config(moved)
    session = zenoh.open(daemon_config(config.zenoh, vehicle_id=config.vehicle_id))
    session.close()
    # and Zenoh's auth is really on: a session without credentials is refused
    with pytest.raises(NoReply):
        GroundClient(list(config.zenoh.listen), vehicle_id=config.vehicle_id)


# ---- the credentials command ------------------------------------------------------------


def _run(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    credentials_command.add_arguments(parser)
    return credentials_command.run(parser.parse_args(list(argv)))


def test_credentials_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    dictionary = tmp_path / "users.txt"
    out = tmp_path / "alice.credentials"
    assert _run("--dictionary", str(dictionary), "add", "alice", "--out", str(out)) == 0
    assert os.stat(dictionary).st_mode & 0o777 == 0o600
    alice = Credentials.from_file(out)
    assert read_dictionary(dictionary) == {"alice": alice.password}
    assert len(alice.password) >= 32
    # adding again is refused without --replace; --replace rotates the password
    assert _run("--dictionary", str(dictionary), "add", "alice") == 2
    assert "exists" in capsys.readouterr().err
    assert _run("--dictionary", str(dictionary), "add", "alice", "--replace") == 0
    rotated = capsys.readouterr().out.strip()
    assert rotated.startswith("alice:") and rotated != f"alice:{alice.password}"
    assert read_dictionary(dictionary)["alice"] == rotated.split(":", 1)[1]
    # an existing file keeps its group-readable mode
    os.chmod(dictionary, 0o640)
    add_user(dictionary, "bob")
    assert os.stat(dictionary).st_mode & 0o777 == 0o640
    remove_user(dictionary, "bob")
    with pytest.raises(ConfigError, match="last user"):
        remove_user(dictionary, "alice")
    assert list(read_dictionary(dictionary)) == ["alice"]


def test_credentials_check(site: Site, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "onboard.toml"
    config.write_text(
        f'vehicle_id = "{VEHICLE}"\n[zenoh]\naccess_control = true\n'
        f'dictionary_file = "{site.dictionary}"\noperators = ["ground1"]\n'
    )
    assert _run("--config", str(config), "check") == 0
    shown = capsys.readouterr().out
    assert "operators (survey, command): ground1" in shown and "every authenticated" in shown
    os.chmod(site.dictionary, 0o604)
    assert _run("--config", str(config), "check") == 2
    assert "zenoh.dictionary_file" in capsys.readouterr().err
