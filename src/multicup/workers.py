"""Worker processes that never outlive the run that started them.

A pool's workers (and a multiprocessing manager's server) are started with :func:`die_with_parent` as their
initializer. On Linux the kernel sends the worker SIGKILL when its parent dies, SIGKILL of the parent
included (``prctl(PR_SET_PDEATHSIG)``). Everywhere, a daemon thread checks once a second that the parent
is still the one that started it, and ends the worker when it is not. An orphan therefore never goes on
computing, or writing into a run folder whose lock its dead parent held. :func:`stop_pool` ends a pool at
once when the parent stops on purpose (Ctrl-C, SIGTERM, an error).

:class:`Terminated` is what SIGTERM raises in a command run by the CLI (:func:`terminate_like_interrupt`),
so a long run stops on SIGTERM as it does on Ctrl-C: its pools stopped, its records kept, resumable. The
CLI exits with 143 for it and 130 for Ctrl-C.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor

#: ``PR_SET_PDEATHSIG`` of ``prctl(2)`` (Linux).
_PR_SET_PDEATHSIG = 1
#: Seconds between a worker's checks that its parent is alive.
WATCH_INTERVAL_S = 1.0


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C's KeyboardInterrupt (exit code 143)."""


def die_with_parent(parent_pid: int, then=None, *args) -> None:
    """Pool initializer: end this process when the process ``parent_pid`` dies (module docstring); then
    run ``then(*args)`` (a further initializer), if given."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # (no libc symbol: the watch thread below still runs)
            pass
    if os.getppid() != parent_pid:  # the parent died before the call above
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(WATCH_INTERVAL_S)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="multicup-parent-watch", daemon=True).start()
    if then is not None:
        then(*args)


def stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel what a process pool has not started and terminate its workers at once."""
    procs = list((getattr(pool, "_processes", None) or {}).values())  # shutdown() forgets them
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    for proc in procs:
        proc.join(timeout=5)


@contextlib.contextmanager
def terminate_like_interrupt() -> Iterator[None]:
    """Within the block, in the main thread, SIGTERM raises :class:`Terminated` (a KeyboardInterrupt), so
    that the code that cleans up after Ctrl-C cleans up after SIGTERM too; the previous handler comes
    back after it."""

    def on_term(signum, frame):
        raise Terminated()

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
