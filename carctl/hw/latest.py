"""A newest-value holder: producers overwrite, consumers read the newest or await the next.

Sources publish snapshots that go stale; a queue would hand out old ones, so there is none.
"""

from __future__ import annotations

import asyncio
from typing import Generic, TypeVar

T = TypeVar("T")


class Latest(Generic[T]):
    """The newest value of one source and a way to wait for the one after it."""

    def __init__(self) -> None:
        self._value: T | None = None
        self._count = 0
        self._waiters: list[asyncio.Future[T]] = []

    @property
    def value(self) -> T | None:
        """The newest value, or ``None`` before the first."""
        return self._value

    @property
    def count(self) -> int:
        """How many values were published so far."""
        return self._count

    def publish(self, value: T) -> None:
        self._value = value
        self._count += 1
        waiters, self._waiters = self._waiters, []
        for fut in waiters:
            if not fut.done():
                fut.set_result(value)

    async def next(self) -> T:
        """The next value published after this call (bound it with ``asyncio.timeout``)."""
        fut: asyncio.Future[T] = asyncio.get_running_loop().create_future()
        self._waiters.append(fut)
        try:
            return await fut
        finally:
            if not fut.done():
                fut.cancel()
            if fut in self._waiters:
                self._waiters.remove(fut)
