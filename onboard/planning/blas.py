"""One BLAS thread for IPOPT's MUMPS.

CasADi's IPOPT links its own OpenBLAS, which starts a thread per core. MUMPS factorises the
NLP's banded KKT matrix in fronts of a few dozen rows, far too small for a second thread to
help: measured at 800 viewpoints (1 km^2, 21 IPOPT iterations) the wall time was the same,
1.1-1.2 s, with one thread or two, but two burnt 0.9-1.0 s of system time on the other core
(the threads spin between calls), which on a companion computer is the core the setpoint
stream runs on. The library's own ``openblas_set_num_threads`` sets it for this process only
(the environment variable would also reach numpy's BLAS); a CasADi without that library
keeps its default.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import casadi as ca

_LIBRARY = "libcasadi-tp-openblas.so.0"


@functools.cache
def single_threaded_blas() -> bool:
    """Set CasADi's OpenBLAS to one thread (once per process); False if it has none."""
    path = Path(ca.__file__).parent / _LIBRARY
    if not path.exists():
        return False
    try:
        library = ctypes.CDLL(str(path))
        library.openblas_set_num_threads(ctypes.c_int(1))
    except (OSError, AttributeError):
        return False
    return True
