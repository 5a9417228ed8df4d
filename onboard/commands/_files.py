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
