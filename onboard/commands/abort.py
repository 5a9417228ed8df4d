"""``onboard abort``: stop a drone's mission (hold, then its end action)."""

from __future__ import annotations

import argparse
import sys

from onboard.commands._ground import add_ground_arguments, open_client


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_ground_arguments(parser)
    parser.add_argument("--mission", help="only if this is the current mission id")


def run(args: argparse.Namespace) -> int:
    from onboard.comms.client import ClientError
    from onboard.config import ConfigError

    try:
        with open_client(args) as client:
            reply = client.command("abort", args.mission)
    except (ClientError, ConfigError) as error:
        print(f"onboard abort: {error}", file=sys.stderr)
        return 1
    if not reply.ok:
        assert reply.error is not None
        print(f"refused ({reply.error.code}): {reply.error.message}", file=sys.stderr)
        return 1
    print(f"abort sent to mission {reply.mission_id}")
    return 0
