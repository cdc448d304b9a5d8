"""Run reports rendered away from the car's process, a few at a time, the newest cached.

Rendering a 30-minute run takes seconds of pure Python and numpy; in a thread of the car's
process it would hold the GIL and stall the control loop. So each report is rendered in a
worker process at a lower CPU priority (``nice``), at most ``jobs`` at once and one at a
time per client; more are refused with the reason rather than queued. A report is kept
(keyed by the file's size and modification time) so asking again costs nothing. The pool
starts with the first report, in a thread: starting a process is not free either.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
from collections import OrderedDict
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

WORKER_NICE = 10
CACHE_ENTRIES = 4
CACHE_BYTES = 32 * 1024 * 1024


class ReportBusy(Exception):
    """No report now: ``str()`` says why; ``per_client`` tells 429 from 503."""

    def __init__(self, reason: str, *, per_client: bool) -> None:
        super().__init__(reason)
        self.per_client = per_client


def _worker_start() -> None:
    """In each worker: below the car's priority, one numpy thread."""
    os.nice(WORKER_NICE)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"


def render_in_worker(path: str) -> str:
    """The report of one telemetry CSV (runs in the worker process)."""
    from carctl.report.html import render_report
    from carctl.report.runs import read_run

    return render_report([read_run(Path(path))])


@dataclass(frozen=True)
class _Key:
    path: str
    size: int
    mtime_ns: int


class ReportJobs:
    def __init__(self, jobs: int = 1) -> None:
        self.jobs = jobs
        self._pool: ProcessPoolExecutor | None = None
        self._running: set[str] = set()  # clients with a report being made
        self._cache: OrderedDict[_Key, str] = OrderedDict()
        self.rendered = 0
        self.cache_hits = 0

    async def render(self, path: Path, client: str) -> str:
        """The report's HTML; raises ReportBusy, or OSError/ValueError for a bad file."""
        if client in self._running:
            raise ReportBusy("a report for you is being made; wait for it", per_client=True)
        st = await asyncio.to_thread(path.stat)
        key = _Key(str(path), st.st_size, st.st_mtime_ns)
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            self.cache_hits += 1
            return hit
        if len(self._running) >= self.jobs:
            raise ReportBusy(
                f"{len(self._running)} report(s) being made; try again in a moment",
                per_client=False,
            )
        self._running.add(client)
        try:
            pool = self._pool or self._start_pool()
            future = await asyncio.to_thread(pool.submit, render_in_worker, str(path))
            html = await asyncio.wrap_future(future)
        except BrokenProcessPool:
            self._pool = None  # a worker died (killed, out of memory): the next one starts anew
            raise ReportBusy("the report worker stopped; try again", per_client=False) from None
        finally:
            self._running.discard(client)
        self.rendered += 1
        self._keep(key, html)
        return html

    def _start_pool(self) -> ProcessPoolExecutor:
        # spawn: a fork of the car's process would copy its threads' locks mid-use.
        self._pool = ProcessPoolExecutor(
            max_workers=self.jobs,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_worker_start,
        )
        return self._pool

    def _keep(self, key: _Key, html: str) -> None:
        self._cache[key] = html
        while len(self._cache) > CACHE_ENTRIES or (
            len(self._cache) > 1 and sum(len(v) for v in self._cache.values()) > CACHE_BYTES
        ):
            self._cache.popitem(last=False)

    async def close(self) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            # Not waiting: a report being made finishes in its own process, the car's
            # shutdown does not wait for it.
            pool.shutdown(wait=False, cancel_futures=True)
