"""``onboard submit FILE``: ask a drone to fly a survey, and follow it.

FILE is a SurveyRequest JSON, a QGroundControl ``.plan``, a KML/KMZ or a GeoJSON area
(``onboard.intake``); the survey options complete or override it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from onboard.commands._files import read_input
from onboard.commands._ground import (
    add_ground_arguments,
    follow,
    open_client,
    positive_seconds,
    status_view,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from onboard.intake import add_override_arguments

    parser.add_argument(
        "request",
        help="SurveyRequest JSON, QGroundControl .plan, KML/KMZ or GeoJSON file ('-': stdin)",
    )
    add_ground_arguments(parser)
    add_override_arguments(parser)
    parser.add_argument(
        "--cameras",
        default=None,
        help="camera library TOML (default: onboard/resources/cameras.toml)",
    )
    parser.add_argument(
        "--wait", action="store_true", help="follow progress until the mission ends"
    )
    parser.add_argument("--start", action="store_true", help="fly as soon as planned (start: true)")
    parser.add_argument(
        "--max-wait", type=positive_seconds, default=3600.0, help="give up following after, s"
    )


class BadRequestFile(Exception):
    """The file cannot be submitted; the message is the one line for stderr."""


def load_request_file(args: argparse.Namespace) -> bytes:
    """The survey query's payload from FILE and the options, after printing what was
    taken from the file and what was ignored. A SurveyRequest JSON is sent as written
    (the daemon checks it); an area file is checked here first, by the same validator.
    """
    import msgspec

    from onboard.cameras import load_camera_aliases, load_camera_library
    from onboard.config import ConfigError
    from onboard.intake import AreaFileError, load_request, overrides_from_args, report_lines

    try:
        data = read_input(args.request)
    except OSError as error:
        raise BadRequestFile(
            f"onboard submit: {args.request}: cannot read ({error.strerror})"
        ) from None
    try:
        overrides = overrides_from_args(args)
        cameras = load_camera_library(args.cameras)
        aliases = load_camera_aliases(args.cameras)
        name = None if args.request == "-" else Path(args.request).name
        loaded = load_request(data, cameras, aliases, overrides, name=name)
    except AreaFileError as error:
        where = error.where if error.where.startswith("--") else f"{args.request}: {error.where}"
        raise BadRequestFile(f"onboard submit: {where}: {error.message}") from None
    except ConfigError as error:
        raise BadRequestFile(f"onboard submit: config: {error}") from None
    if not loaded.is_request_json or loaded.area.took:
        for line in report_lines(loaded.area, args.request):
            print(line)
    data = loaded.payload
    if args.start:
        try:
            body = msgspec.json.decode(data)
        except msgspec.DecodeError as error:
            raise BadRequestFile(f"onboard submit: {args.request}: not JSON: {error}") from None
        if isinstance(body, dict):
            body["start"] = True
            data = msgspec.json.encode(body)
    return data


def run(args: argparse.Namespace) -> int:
    from onboard.comms.client import ClientError
    from onboard.config import ConfigError

    try:
        data = load_request_file(args)
    except BadRequestFile as error:
        print(error, file=sys.stderr)
        return 2
    try:
        with open_client(args) as client:
            reply = client.submit(data)
            if not reply.accepted:
                refusal = reply.error
                assert refusal is not None
                where = f" [{refusal.field}]" if refusal.field else ""
                print(f"refused ({refusal.code}){where}: {refusal.message}", file=sys.stderr)
                return 1
            print(f"accepted: mission {reply.mission_id}")
            if not args.wait:
                return 0
            final = follow(
                client.subscribe_status,
                reply.mission_id or "",
                timeout_s=args.max_wait,
                view=status_view(sys.stdout),
            )
    except (ClientError, ConfigError) as error:
        print(f"onboard submit: {error}", file=sys.stderr)
        return 1
    if final is None:
        return 1
    if final.recording:
        print(f"recording: {final.recording}")
    if final.last_error:
        print(f"mission ended with an error: {final.last_error}", file=sys.stderr)
        return 1
    return 0
