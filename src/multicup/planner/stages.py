"""The bookkeeping of one planner run: the time of each stage, the candidate counts, and the jobs that run
on a second thread beside the convolution.

Nothing here changes a result: :class:`PlanLog` fills ``Plan.timing_ms`` and ``Plan.counts``, and
:class:`Job` returns the same value whether it ran on a pool thread or at once.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import Executor
from contextlib import contextmanager
from typing import Callable, Generic, Iterator, Protocol, TypeVar

T = TypeVar("T")
T_co = TypeVar("T_co", covariant=True)


class PlanLog:
    """Milliseconds per stage and candidates left after each stage, for one call of the planner.

    Attributes
    ----------
    ms : dict of float, milliseconds per stage (a stage entered twice accumulates)
    counts : dict of int, in the order the stages set them (the order of ``plan.json``'s ``counts``)
    warnings : list of str, what the caller should know about a plan that is not an error (e.g. limits
        that leave nothing to plan on)
    """

    def __init__(self) -> None:
        self.ms: dict[str, float] = {}
        self.counts: dict[str, int] = {}
        self.warnings: list[str] = []
        self._t0 = time.perf_counter()

    def add(self, stage: str, seconds: float) -> None:
        """Add ``seconds`` of run time to ``stage``."""
        self.ms[stage] = self.ms.get(stage, 0.0) + seconds * 1e3

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time the ``with`` block under ``name``."""
        t = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - t)

    def timing_ms(self) -> dict[str, float]:
        """The stage times and ``total``, the milliseconds since the log was made."""
        out = dict(self.ms)
        out["total"] = (time.perf_counter() - self._t0) * 1e3
        return out


class Deferred(Protocol[T_co]):
    """A value that may still be computing; :meth:`result` waits for it, :meth:`ready` says whether it
    would."""

    def result(self) -> T_co: ...

    def ready(self) -> bool: ...


class Job(Generic[T]):
    """``fn(*args)`` run on ``pool`` (or at once when ``pool`` is None); its run time is logged under
    ``stage`` either way."""

    def __init__(self, pool: Executor | None, log: PlanLog, stage: str, fn: Callable[..., T], *args) -> None:
        def run() -> T:
            t = time.perf_counter()
            try:
                return fn(*args)
            finally:
                log.add(stage, time.perf_counter() - t)

        self._future = pool.submit(run) if pool is not None else None
        self._value = run() if pool is None else None

    def result(self) -> T:
        """The value (waits for the pool thread)."""
        return self._future.result() if self._future is not None else self._value

    def ready(self) -> bool:
        """The value is there (:meth:`result` would not wait)."""
        return self._future is None or self._future.done()


class Once(Generic[T]):
    """``fn(*args)`` computed once, by whichever thread asks first: queued on ``pool`` (when given) and
    computed by the caller of :meth:`result` if the pool has not started it by then, so that a thread with
    nothing else to do takes it over. Its run time is logged under ``stage`` once."""

    def __init__(self, pool: Executor | None, log: PlanLog, stage: str, fn: Callable[..., T], *args) -> None:
        self._lock = threading.Lock()
        self._done = False
        self._value: T | None = None
        self._error: BaseException | None = None
        self._call = (log, stage, fn, args)
        if pool is not None:
            pool.submit(self.result)

    def result(self) -> T:
        """The value: computed now if no thread has started it, else waited for. A failure is computed once
        too: every later call raises the same exception."""
        with self._lock:
            if not self._done:
                log, stage, fn, args = self._call
                t = time.perf_counter()
                try:
                    self._value = fn(*args)
                except BaseException as exc:
                    self._error = exc
                    raise
                finally:
                    self._done = True
                    log.add(stage, time.perf_counter() - t)
            if self._error is not None:
                raise self._error
        return self._value  # type: ignore[return-value]

    def ready(self) -> bool:
        """The value is there."""
        return self._done


class Lazy(Generic[T]):
    """A value built by ``fn()`` on first use."""

    def __init__(self, fn: Callable[[], T]) -> None:
        self._fn, self._done, self._value = fn, False, None

    def result(self) -> T:
        """The value (built now if it was not yet)."""
        if not self._done:
            self._value, self._done = self._fn(), True
        return self._value

    def ready(self) -> bool:
        """The value was built."""
        return self._done
