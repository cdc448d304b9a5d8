"""Background-task helpers shared by the device clients, fakes and runtime."""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any


async def cancel_and_wait(task: asyncio.Task[Any] | None) -> None:
    """Cancel ``task`` and wait until it has really finished (no-op for ``None``).

    Awaiting matters: a stop() that returns while the task still runs would let it touch
    a transport that is being closed.
    """
    if task is None:
        return
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
