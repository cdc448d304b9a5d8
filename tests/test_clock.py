from __future__ import annotations

import asyncio
import time

import pytest

from carctl.clock import MonotonicClock, SteppedClock


async def test_stepped_clock_wakes_sleepers_in_order() -> None:
    clock = SteppedClock()
    woke: list[tuple[str, float]] = []

    async def sleeper(name: str, dt: float) -> None:
        await clock.sleep(dt)
        woke.append((name, clock.now()))

    tasks = [asyncio.create_task(sleeper("b", 0.2)), asyncio.create_task(sleeper("a", 0.1))]
    await asyncio.sleep(0)
    assert clock.next_deadline() == pytest.approx(0.1)
    clock.advance(0.15)
    await asyncio.sleep(0)
    assert woke == [("a", 0.15)]
    clock.advance(0.1)
    await asyncio.gather(*tasks)
    assert [n for n, _ in woke] == ["a", "b"]


def test_stepped_clock_never_runs_backwards() -> None:
    clock = SteppedClock(5.0)
    with pytest.raises(ValueError):
        clock.set(4.0)
    with pytest.raises(ValueError):
        clock.advance(-1.0)


async def test_monotonic_clock_is_the_process_clock_and_sleeps_on_it() -> None:
    clock = MonotonicClock()
    before = time.monotonic()
    start = clock.now()
    assert before <= start <= time.monotonic()  # time.monotonic, not the settable wall clock
    await clock.sleep(0.02)
    assert clock.now() - start >= 0.02

    ran: list[bool] = []
    other = asyncio.get_running_loop().call_soon(ran.append, True)
    await clock.sleep(-1.0)  # a deadline already past: no error, and it still yields
    assert ran == [True]
    other.cancel()
