"""Run reports rendered away from the car's process, a few at a time, the newest cached.

Rendering a 30-minute run takes seconds of pure Python and numpy; in a thread of the car's
process it would hold the GIL and stall the control loop. So each report is rendered in a
worker process at a lower CPU priority (``nice`` +10), at most ``jobs`` at once and one at
a time per client; more are refused with the reason rather than queued. The workers are
started from a thread of their own that runs at that priority (Linux keeps ``nice`` per
thread, and a child inherits its parent thread's), so even a worker's start-up — a
fresh interpreter importing carctl — runs below the car. A report is kept
(keyed by the file's size and modification time) so asking again costs no rendering, and
it is sent in chunks, so writing a few MB never takes one long turn of the loop. The pool
starts with the first report, in a thread: starting a process is not free either.
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing
import os
from collections import OrderedDict
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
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


def _lower_priority() -> None:
    """For the thread that starts the workers (and the pool's own manager thread, which
    it starts): nice is per thread on Linux, and inherited by what it starts."""
    with contextlib.suppress(OSError):
        os.nice(WORKER_NICE)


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
    """At most ``jobs`` renders at once; each client holds one slot while its report is
    made *and sent* (a cached report of a few MB is still a few MB to write)."""

    def __init__(self, jobs: int = 1) -> None:
        self.jobs = jobs
        self._pool: ProcessPoolExecutor | None = None
        self._starter = ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="report starter", initializer=_lower_priority
        )
        self._clients: set[str] = set()  # clients with a report being made or sent
        self._rendering = 0
        self._cache: OrderedDict[_Key, bytes] = OrderedDict()
        self.rendered = 0
        self.cache_hits = 0

    @contextlib.contextmanager
    def slot(self, client: str) -> Iterator[None]:
        """One report at a time per client; raises ReportBusy for a second one."""
        if client in self._clients:
            raise ReportBusy("a report for you is on its way; wait for it", per_client=True)
        self._clients.add(client)
        try:
            yield
        finally:
            self._clients.discard(client)

    async def render(self, path: Path) -> bytes:
        """The report's HTML (UTF-8); raises ReportBusy, or OSError/ValueError for a bad file."""
        st = await asyncio.to_thread(path.stat)
        key = _Key(str(path), st.st_size, st.st_mtime_ns)
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            self.cache_hits += 1
            return hit
        if self._rendering >= self.jobs:
            raise ReportBusy(
                f"{self._rendering} report(s) being made; try again in a moment",
                per_client=False,
            )
        self._rendering += 1
        try:
            pool = self._pool or self._start_pool()
            loop = asyncio.get_running_loop()
            future = await loop.run_in_executor(
                self._starter, pool.submit, render_in_worker, str(path)
            )
            html = await asyncio.wrap_future(future)
        except BrokenProcessPool:
            self._pool = None  # a worker died (killed, out of memory): the next one starts anew
            raise ReportBusy("the report worker stopped; try again", per_client=False) from None
        finally:
            self._rendering -= 1
        body = await asyncio.to_thread(html.encode, "utf-8")
        self.rendered += 1
        self._keep(key, body)
        return body

    def _start_pool(self) -> ProcessPoolExecutor:
        # spawn: a fork of the car's process would copy its threads' locks mid-use.
        self._pool = ProcessPoolExecutor(
            max_workers=self.jobs,
            mp_context=multiprocessing.get_context("spawn"),
        )
        return self._pool

    def _keep(self, key: _Key, body: bytes) -> None:
        self._cache[key] = body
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
        self._starter.shutdown(wait=False)
