"""Heavy work (map building, raceline) off the per-scan path, adopted on the scan clock.

A job runs on a worker thread (numpy and scipy release the GIL for their heavy parts) and
its result is adopted at the first scan at least ``min_delay`` after it was submitted
whose stamp finds it done, so a scan step never waits for it. In lockstep (the fast
simulator, whose clock runs only when the pipeline does) the scan at ``deadline`` waits
for the result instead, so a run is the same whatever the host's load.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor, wait
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")


@dataclass
class _Pending(Generic[T]):
    future: Future[T]
    deadline: float


class Background(Generic[T]):
    """At most one job in flight; a newer job replaces the wait for an older one."""

    def __init__(self, lockstep_delay: float = 2.0) -> None:
        self.lockstep = False
        self.lockstep_delay = lockstep_delay
        self._pool: ThreadPoolExecutor | None = None
        self._pending: _Pending[T] | None = None
        self.waited = 0.0  # s of wall time scans spent waiting for results (lockstep)

    @property
    def busy(self) -> bool:
        return self._pending is not None

    def submit(self, stamp: float, fn: Callable[[], T]) -> None:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="carctl-race")
        self._pending = _Pending(self._pool.submit(fn), stamp + self.lockstep_delay)

    def poll(self, stamp: float) -> T | None:
        """The result, once due; re-raises the job's exception."""
        p = self._pending
        if p is None:
            return None
        if self.lockstep:
            if stamp < p.deadline:
                return None
        elif not p.future.done():
            return None
        self._pending = None
        if not p.future.done():
            t0 = time.perf_counter()
            wait([p.future])
            self.waited += time.perf_counter() - t0
        return p.future.result()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
