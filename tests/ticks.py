"""Waiting on the control loop's ticks instead of the wall clock.

The runtime's control loop hands the VESC client one command per tick (braking or not),
so wrapping ``runtime.vesc.send`` gives an event per tick: a test looks at its condition
after every tick, or waits a counted number of ticks, however fast or slow the machine.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

from carctl.messages import CONTROL_DT, MotorCommand


class ControlTicks:
    def __init__(self, runtime: Any) -> None:
        self.count = 0  # commands sent since this watch began
        self._sent = asyncio.Event()
        send: Callable[[MotorCommand], bool] = runtime.vesc.send

        def counting(cmd: MotorCommand) -> bool:
            ok = send(cmd)
            self.count += 1
            self._sent.set()
            return ok

        runtime.vesc.send = counting

    async def next(self) -> None:
        """Until the control loop sends its next command."""
        self._sent.clear()
        await self._sent.wait()

    async def until(self, pred: Callable[[], bool], within: float = 4.0) -> None:
        """Until ``pred`` holds, looked at after every tick; TimeoutError after ``within``
        seconds (a stalled or stopped control loop)."""
        async with asyncio.timeout(within):
            while not pred():
                await self.next()

    async def wait(self, n: int) -> None:
        """Until ``n`` more ticks have sent their command."""
        target = self.count + n
        await self.until(lambda: self.count >= target, within=4.0 + 5 * n * CONTROL_DT)


async def eventually(pred: Callable[[], bool], within: float = 2.0) -> None:
    """Until ``pred`` holds, for state that has no event to wait on (a fake server's count
    of clients, a client noticing a hang-up): looked at every 5 ms, bounded by ``within``.
    Never a fixed wait: it returns as soon as the condition holds."""
    async with asyncio.timeout(within):
        while not pred():  # noqa: ASYNC110 - nothing to await but the condition itself
            await asyncio.sleep(0.005)
