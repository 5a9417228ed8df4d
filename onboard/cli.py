"""The one entry point, ``onboard``.

Each subcommand lives in ``onboard/commands/<name>.py`` with ``add_arguments(parser)`` and
``run(args) -> int`` and is imported only when chosen, so ``onboard plan`` does not pay for
MAVSDK or Zenoh start-up and a ground station without the flight stack still works.

``onboard plan`` loads numpy with one OpenBLAS thread, as the daemon's planner worker runs
(``onboard.mission.planner.CHILD_THREAD_ENV``): a plan's linear algebra is far too small for
a pool. Measured on 2 cores (``bench/plan_cli.py``, 15 viewpoints, same PLAN.json): numpy's
second thread spun 0.2 s of CPU on the other core (0.58-0.69 -> 0.37-0.45 s per process),
and when that core was busy its start and join cost the wall time up to 70 ms.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import os
import sys
from collections.abc import Iterator, Sequence
from typing import NoReturn

# name -> one-line help; the module onboard.commands.<name> implements it.
SUBCOMMANDS: dict[str, str] = {
    "grid": "survey request -> altitude, GSD, spacings, v_blur and ordered viewpoints",
    "plan": "planning problem -> minimum-time trajectory (PLAN.json)",
    "sim": "run the PX4-like simulated autopilot (MAVLink over UDP)",
    "daemon": "run the onboard daemon (Zenoh API, planner, MAVSDK offboard, MCAP recording)",
    "submit": "send a survey request to a drone over Zenoh and follow its progress",
    "status": "show a drone's mission status over Zenoh",
    "abort": "abort a drone's mission over Zenoh",
    "analyze": "post-flight report from MCAP recordings",
    "credentials": "manage the Zenoh users allowed to talk to the daemon (access control)",
    "demo": "the whole system on the embedded defaults: simulator, daemon, a survey flown",
}

# Subcommands whose process needs no BLAS thread pool (see the module docstring).
SINGLE_BLAS_THREAD = frozenset({"plan"})
# What OpenBLAS reads for its thread count, in its order; a user's own setting wins.
_OPENBLAS_THREAD_ENV = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")


class OneLineParser(argparse.ArgumentParser):
    """Bad arguments are one line on stderr and exit code 2, like every other bad input
    (argparse's own error prints the whole usage first)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (--help lists the options)\n")


def _module_name(name: str) -> str:
    return f"onboard.commands.{name}"


def build_parser(available: Sequence[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="onboard", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in available:
        sub.add_parser(name, help=SUBCOMMANDS[name], add_help=False)
    return parser


def _available() -> list[str]:
    found = []
    for name in SUBCOMMANDS:
        if importlib.util.find_spec(_module_name(name)) is not None:
            found.append(name)
    return found


@contextlib.contextmanager
def _blas_threads(name: str) -> Iterator[None]:
    """One OpenBLAS thread for the BLAS libraries ``name`` loads; the environment after.

    OpenBLAS reads the variable once, when its library loads, so this only reaches the
    libraries first loaded inside (in-process callers that already imported numpy keep
    theirs), and nothing this process starts afterwards inherits it.
    """
    if name not in SINGLE_BLAS_THREAD or any(key in os.environ for key in _OPENBLAS_THREAD_ENV):
        yield
        return
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    try:
        yield
    finally:
        os.environ.pop("OPENBLAS_NUM_THREADS", None)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    available = _available()
    if not argv or argv[0] not in available:
        build_parser(available).parse_args(argv)  # prints usage / error and exits
        return 2
    name, rest = argv[0], argv[1:]
    with _blas_threads(name):
        module = importlib.import_module(_module_name(name))
        parser = OneLineParser(prog=f"onboard {name}", description=SUBCOMMANDS[name])
        module.add_arguments(parser)
        args = parser.parse_args(rest)
        return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
