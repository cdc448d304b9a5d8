from __future__ import annotations

import asyncio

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


def test_monotonic_clock_moves_forward() -> None:
    clock = MonotonicClock()
    a = clock.now()
    assert clock.now() >= a
