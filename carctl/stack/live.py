"""The car in real time: its runtime on devices (the car's or the simulator's fakes) and what
the process serves around it — recording, telemetry CSV, the HUD, named background
services — started in one order and torn down in one order, brake first.

``carctl run`` and every real-time ``carctl sim`` build their car here; only the devices
(and, in the simulator, the ground truth added to telemetry) differ.
"""

from __future__ import annotations

import asyncio
import logging
import sys
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from carctl.clock import Clock
from carctl.config import Config
from carctl.hw.gamepad import Gamepad
from carctl.params import ParamStore
from carctl.pipeline.base import Driver
from carctl.runtime.loops import Runtime
from carctl.tasks import cancel_and_wait
from carctl.telemetry import TelemetryFrame
from carctl.telemetry.sink import TelemetrySink, sample_forever
from carctl.web.service import HudService, start_hud

log = logging.getLogger(__name__)

FrameSource = Callable[[], TelemetryFrame]


@dataclass
class LiveOptions:
    """What the process serves and records around the car."""

    autodrive: bool = False  # the simulator holds the dead-man (refused off loopback)
    hud: bool = False
    record: Path | None = None
    telemetry: TelemetrySink | None = None
    gamepad: Gamepad | None = None
    driver: Driver | None = None  # a driver instance to start with (e.g. on a saved map)
    # Adds to the runtime's own telemetry frame (the simulator's ground truth).
    frame: Callable[[Runtime], FrameSource] | None = None
    out: TextIO = field(default_factory=lambda: sys.stdout)


class LiveStack:
    """One car in real time. ``async with`` it, or :meth:`start` / :meth:`stop`
    (safe to call twice)."""

    def __init__(
        self, config: Config, store: ParamStore, clock: Clock, options: LiveOptions
    ) -> None:
        self.config = config
        self.store = store
        self.clock = clock
        self.options = options
        self.runtime = Runtime(
            config,
            store,
            clock,
            autodrive=options.autodrive,
            gamepad=options.gamepad,
            driver=options.driver,
        )
        self.hud: HudService | None = None
        self._services: list[asyncio.Task[None]] = []
        self._sampler: asyncio.Task[None] | None = None
        self._stopped = False

    @property
    def frame(self) -> FrameSource:
        make = self.options.frame
        return make(self.runtime) if make is not None else self.runtime.telemetry_frame

    def say(self, line: str) -> None:
        print(line, file=self.options.out, flush=True)

    async def start(self) -> None:
        """Devices and loops first (the car brakes from its first tick), then what is served
        around them. A failure part-way stops what started, brake first."""
        try:
            await self.runtime.start()
            if self.options.record is not None:
                self.say(f"Recording: {self.runtime.recorder.start(self.options.record)}")
            if self.options.hud and self.config.web.enabled:
                self.hud = await start_hud(
                    self.config, self.store, self.runtime, self.clock, self.frame
                )
                self.say(f"HUD: {self.hud.url}")
            if self.options.telemetry is not None:
                self._sampler = asyncio.create_task(
                    sample_forever(self.options.telemetry, self.frame, self.clock),
                    name="telemetry",
                )
        except BaseException:
            await self.stop()
            raise

    def add_service(self, coro: Coroutine[Any, Any, None], name: str) -> asyncio.Task[None]:
        """A named background task that stops (first) with the stack."""
        task = asyncio.create_task(coro, name=name)
        self._services.append(task)
        return task

    async def stop(self) -> None:
        """Brake, stop the services, the loops and devices, write the last telemetry row,
        close the HUD (letting any dead-man go), finish the recording."""
        if self._stopped:
            return
        self._stopped = True
        rt = self.runtime
        rt.brake_now("stopping")
        for task in self._services:
            await cancel_and_wait(task)
        await cancel_and_wait(self._sampler)
        await rt.stop()  # brakes again, then the loops and the devices
        sink = self.options.telemetry
        if sink is not None:
            sink.sample(self.frame())  # the last row holds the end of the run
            sink.close()
        if self.hud is not None:
            await self.hud.close()
        await asyncio.to_thread(rt.recorder.close)  # the car is braked: finish the file

    async def __aenter__(self) -> LiveStack:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()
