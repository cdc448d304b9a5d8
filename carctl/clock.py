"""Time sources.

Every component takes time from a :class:`Clock` so the simulator's fast mode can step time
deterministically and tests can freeze or advance it; nothing calls ``time.time()``.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    """Seconds on a monotonic time line, and a way to wait on it."""

    def now(self) -> float: ...

    async def sleep(self, seconds: float) -> None: ...


class MonotonicClock:
    """Real time for the car and the real-time simulator."""

    def now(self) -> float:
        return time.monotonic()

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds))


class SteppedClock:
    """Simulated time that only moves when told to.

    ``advance`` wakes every coroutine whose ``sleep`` deadline has passed, in deadline order,
    so tests of the asynchronous stack run on simulated time.
    """

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)
        self._sleepers: list[tuple[float, int, asyncio.Future[None]]] = []
        self._counter = itertools.count()

    def now(self) -> float:
        return self._now

    def set(self, t: float) -> None:
        if t < self._now:
            raise ValueError(f"time cannot run backwards ({t} < {self._now})")
        self._now = float(t)
        self._wake()

    def advance(self, dt: float) -> None:
        if dt < 0:
            raise ValueError(f"time cannot run backwards (dt={dt})")
        self.set(self._now + dt)

    async def sleep(self, seconds: float) -> None:
        if seconds <= 0:
            await asyncio.sleep(0)
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        heapq.heappush(self._sleepers, (self._now + seconds, next(self._counter), fut))
        await fut

    def next_deadline(self) -> float | None:
        """The earliest pending sleep deadline, for drivers that step to it."""
        while self._sleepers and self._sleepers[0][2].done():
            heapq.heappop(self._sleepers)
        return self._sleepers[0][0] if self._sleepers else None

    def _wake(self) -> None:
        while self._sleepers and self._sleepers[0][0] <= self._now:
            _, _, fut = heapq.heappop(self._sleepers)
            if not fut.done():
                fut.set_result(None)
