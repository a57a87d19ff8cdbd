"""Keep freed memory inside a long-running service process (glibc's ``malloc``), so that each request
does not pay to hand its arrays back to the kernel and to fault fresh pages in for the next one.

By default glibc serves large allocations (from 128 KiB, a threshold it raises as it sees larger
blocks freed, up to 32 MiB) with ``mmap`` and unmaps them on ``free``, and trims its heaps when their
free tops pass a threshold. A plan allocates and frees tens of megabytes of arrays, and in a process
with several threads (ZeroMQ's I/O thread, the planner's worker) each unmap stalls the other cores.
Measured on the project's 2-core box (``docs/benchmarks.md``), a 640x480 request to
``multicup serve`` with glibc's defaults faulted 3300-6900 pages in again (13-27 MB), and dropping a plan's
result took 1.6-1.8 ms; with the thresholds raised, 6-14 pages and 0.06 ms, and the service's own work
per request fell from 4.3-5.9 to 3.1-3.5 ms.

:func:`keep_freed_memory` raises both thresholds with ``mallopt``. The process then keeps its high-water
mark of memory (which a service reaches on its first requests anyway) instead of returning and
re-faulting it. ``multicup serve`` calls it at start; it is a setting of the whole process, so library
code never calls it on its own.
"""

from __future__ import annotations

import ctypes
import sys

from multicup.errors import ConfigError

#: ``mallopt`` parameters (glibc ``malloc.h``).
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
#: The default mmap threshold: glibc's own ceiling for its dynamic threshold on 64-bit systems.
MMAP_THRESHOLD = 32 * 1024 * 1024


def keep_freed_memory(mmap_threshold_bytes: int = MMAP_THRESHOLD,
                      trim_threshold_bytes: int = 256 * 1024 * 1024) -> bool:
    """Serve allocations below ``mmap_threshold_bytes`` from the heap and trim it only when more than
    ``trim_threshold_bytes`` lie free at its top. Returns True when glibc accepted both; False where the
    C library has no ``mallopt`` (not Linux; nothing is changed), or where it refused either (a C library
    other than glibc may refuse both; when only the trim threshold is refused, the mmap one stays).
    Raises ConfigError for a threshold that is not a positive integer below 2**31 (a C int)."""
    for name, v in (("mmap_threshold_bytes", mmap_threshold_bytes), ("trim_threshold_bytes", trim_threshold_bytes)):
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise ConfigError(f"{name} must be a positive integer (bytes), got {v!r}")
        if v >= 2**31:
            raise ConfigError(f"{name} must be below 2**31 (mallopt takes an int), got {v}")
    if not sys.platform.startswith("linux"):  # (macOS and Windows have no mallopt)
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library the process already runs on
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    ok = mallopt(M_MMAP_THRESHOLD, mmap_threshold_bytes) == 1
    return mallopt(M_TRIM_THRESHOLD, trim_threshold_bytes) == 1 and ok
