"""A command's input file (or ``-``, stdin), read with a size cap.

Unbounded, ``onboard plan /dev/zero`` (or a runaway pipe, a disk image passed by mistake)
read until a MemoryError traceback, or until the OOM killer took the machine's other
processes first. The cap is the largest survey request the daemon can be configured to take
(``zenoh.max_request_bytes`` <= 64 MiB), far above any real PROBLEM.json or area file.
"""

from __future__ import annotations

import errno
import sys
from pathlib import Path

MAX_INPUT_BYTES = 64 * 1024 * 1024


def read_input(source: str | Path, limit: int = MAX_INPUT_BYTES) -> bytes:
    """The bytes of ``source`` (``-``: stdin); an OSError (``strerror`` says why) if it cannot
    be read or holds more than ``limit`` bytes."""
    if str(source) == "-":
        data = sys.stdin.buffer.read(limit + 1)
    else:
        with open(source, "rb") as handle:
            data = handle.read(limit + 1)
    if len(data) > limit:
        raise OSError(errno.EFBIG, f"more than {limit} bytes ({limit / 2**20:g} MiB)")
    return data


# What a ``--plot`` can write (matplotlib's savefig by suffix).
PLOT_SUFFIXES = (".png", ".pdf", ".svg")


def plot_path_problem(path: Path, option: str = "--plot") -> str | None:
    """Why ``path`` cannot take a plot, checked before the work it would show: ``p.xyz``
    was a traceback from savefig after a whole solve, a directory or a name without a
    suffix silently became ``NAME.png`` beside it, a missing directory exit 1 after the
    grid had been printed."""
    if path.name in ("", ".", "..") or path.is_dir():
        return f"{option}: cannot write {path}: it is a directory, not an image file"
    if path.suffix.lower() not in PLOT_SUFFIXES:
        return f"{option}: cannot write {path}: the name must end in {', '.join(PLOT_SUFFIXES)}"
    if not path.parent.is_dir():
        return f"{option}: cannot write {path}: {path.parent} is not a directory"
    return None
