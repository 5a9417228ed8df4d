"""``onboard credentials``: manage the Zenoh users allowed to talk to the daemon.

The daemon's ``zenoh.dictionary_file`` is Zenoh's own usrpwd dictionary (``user:password``
per line), so Zenoh authenticates ground stations itself; this command only writes that file
safely (random passwords, never readable by others) and checks a config against it::

    sudo onboard credentials add alice --out alice.credentials   # give this file to alice
    sudo onboard credentials check --config /etc/onboard/onboard.toml

Passwords are stored as given, not hashed: usrpwd proves the password with an HMAC over a
nonce, so both ends need the same secret and a "hash" would simply be the password. A long
random one is the protection. Run as ``python -m onboard.commands.credentials`` too.
"""

from __future__ import annotations

import argparse
import os
import secrets
import sys
from pathlib import Path

from onboard.comms.zenoh_config import (
    Credentials,
    access_control_extra,
    parse_dictionary,
    read_secret_file,
)
from onboard.config import ConfigError, load_config

#: 24 random bytes, URL-safe base64: 32 characters, no ':' or white space.
PASSWORD_BYTES = 24


def generate_password() -> str:
    return secrets.token_urlsafe(PASSWORD_BYTES)


def _read_users(dictionary: Path) -> dict[str, str]:
    if not dictionary.exists():
        return {}
    text = read_secret_file(dictionary, str(dictionary))
    return (
        parse_dictionary(text, source=str(dictionary), key=str(dictionary)) if text.strip() else {}
    )


def _write_private(path: Path, text: str, *, exclusive: bool = False) -> None:
    """Write ``text`` to a file only its owner can read when new; an existing file keeps its
    owner, group and mode (e.g. root:onboard 0640), which a rename over it would lose."""
    flags = os.O_WRONLY | os.O_CREAT | (os.O_EXCL if exclusive else os.O_TRUNC)
    fd = os.open(path, flags, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as handle:
        handle.write(text)
        handle.flush()
        os.fsync(handle.fileno())


def _write_users(dictionary: Path, users: dict[str, str]) -> None:
    _write_private(dictionary, "".join(f"{user}:{password}\n" for user, password in users.items()))


def add_user(
    dictionary: str | Path,
    user: str,
    password: str | None = None,
    *,
    replace: bool = False,
) -> Credentials:
    """Add ``user`` to the dictionary (created 0600 if absent); its credentials, to hand over.

    A random password is generated unless one is given. An existing user is refused unless
    ``replace`` (which is how a leaked password is rotated).
    """
    dictionary = Path(dictionary)
    credentials = Credentials(user, password or generate_password())
    users = _read_users(dictionary)
    if user in users and not replace:
        raise ConfigError(f"{dictionary}: user {user!r} exists (use --replace to rotate it)")
    users[user] = credentials.password
    _write_users(dictionary, users)
    return credentials


def remove_user(dictionary: str | Path, user: str) -> None:
    dictionary = Path(dictionary)
    users = _read_users(dictionary)
    if user not in users:
        raise ConfigError(f"{dictionary}: no user {user!r}")
    del users[user]
    if not users:
        raise ConfigError(
            f"{dictionary}: {user!r} is the last user; an empty dictionary turns Zenoh's "
            "authentication off, so the daemon refuses it"
        )
    _write_users(dictionary, users)


def write_credentials(path: str | Path, credentials: Credentials, *, force: bool = False) -> None:
    """The ground station's one-line ``user:password`` file, mode 0600."""
    path = Path(path)
    try:
        _write_private(path, f"{credentials.user}:{credentials.password}\n", exclusive=not force)
    except FileExistsError:
        raise ConfigError(f"{path} exists (use --force to overwrite it)") from None


# ---- the subcommand -------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="daemon config (TOML) naming zenoh.dictionary_file")
    parser.add_argument("--dictionary", help="the dictionary file (default: from the config)")
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    add = actions.add_parser("add", help="add a user with a random password")
    add.add_argument("user")
    add.add_argument("--out", help="write the user's credentials file here (mode 0600)")
    add.add_argument("--replace", action="store_true", help="rotate an existing user")
    add.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    remove = actions.add_parser("remove", help="remove a user")
    remove.add_argument("user")
    actions.add_parser(
        "check", help="check the config's access-control files and show who may do what"
    )


def _dictionary(args: argparse.Namespace) -> Path:
    if args.dictionary:
        return Path(args.dictionary)
    return Path(load_config(args.config).zenoh.dictionary_file)


def _check(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    settings = config.zenoh
    if not settings.access_control:
        print(
            "zenoh.access_control is off: anyone reaching",
            ", ".join(settings.listen) or "the session",
            "may query survey and command",
        )
        return 0
    access_control_extra(settings, config.vehicle_id)  # raises ConfigError with the key
    users = _read_users(Path(settings.dictionary_file))
    observers = (
        "every authenticated user"
        if "*" in settings.observers
        else ", ".join(sorted({*settings.observers, *settings.operators}))
    )
    print(f"{settings.dictionary_file}: {len(users)} users ({', '.join(sorted(users))})")
    print(f"operators (survey, command): {', '.join(settings.operators)}")
    print(f"observers (status, telemetry, events, liveliness): {observers}")
    return 0


def run(args: argparse.Namespace) -> int:
    try:
        if args.action == "check":
            return _check(args)
        dictionary = _dictionary(args)
        if args.action == "remove":
            remove_user(dictionary, args.user)
            print(f"removed {args.user!r} from {dictionary}; restart the daemon to apply")
            return 0
        if args.out and Path(args.out).exists() and not args.force:
            raise ConfigError(f"{args.out} exists (use --force to overwrite it)")
        credentials = add_user(dictionary, args.user, replace=args.replace)
        if args.out:
            write_credentials(args.out, credentials, force=args.force)
            print(f"added {args.user!r} to {dictionary}; credentials in {args.out}")
        else:
            print(
                f"added {args.user!r} to {dictionary}; the ground station's credentials:",
                file=sys.stderr,
            )
            print(f"{credentials.user}:{credentials.password}")
        print(
            "restart the daemon to apply; list the user in zenoh.operators or zenoh.observers",
            file=sys.stderr,
        )
        return 0
    except ConfigError as error:
        print(f"onboard credentials: {error}", file=sys.stderr)
        return 2


def main() -> int:
    parser = argparse.ArgumentParser(
        prog="onboard credentials", description=__doc__.splitlines()[0]
    )
    add_arguments(parser)
    return run(parser.parse_args())


if __name__ == "__main__":
    sys.exit(main())
