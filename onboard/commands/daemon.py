"""``onboard daemon --config FILE``: the service that runs on the drone (onboard/service/)."""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys

from onboard.config import ConfigError, load_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="TOML file merged over onboard/resources/onboard.toml")
    parser.add_argument(
        "--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"]
    )


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=args.log_level,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        config = load_config(args.config)
        from onboard.comms.zenoh_config import access_control_extra

        access_control_extra(config.zenoh, config.vehicle_id)  # secrets checked before flying
    except ConfigError as error:
        print(f"onboard daemon: {error}", file=sys.stderr)
        return 2
    from onboard.service.serve import serve

    return asyncio.run(serve(config))
