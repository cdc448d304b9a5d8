"""``carctl run``: the car's own process on the real LiDAR, VESC and gamepad.

There is no ``--autodrive`` here (safety rule 4): motor power needs a held dead-man. On
SIGTERM / SIGINT, or when anything in the run fails, the stack brakes before anything is
torn down (:meth:`carctl.stack.live.LiveStack.stop`). This module imports nothing of the
simulator: the car's process never loads it.
"""

from __future__ import annotations

import asyncio
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from carctl.clock import Clock, MonotonicClock
from carctl.config import Config
from carctl.daemon.monitor import ServiceMonitor
from carctl.daemon.notify import Notifier
from carctl.hw.gamepad import Gamepad
from carctl.params import ParamStore
from carctl.pipeline.base import Driver
from carctl.runtime.loops import Runtime
from carctl.stack.live import LiveOptions, LiveStack
from carctl.tasks import stop_on_signals
from carctl.telemetry.sink import TelemetrySink


@dataclass
class CarRun:
    """How ``carctl run`` (or a test) runs the car: besides the configuration, what is
    injected (clock, gamepad, systemd notifier) and what is recorded."""

    clock: Clock | None = None
    gamepad: Gamepad | None = None
    stop: asyncio.Event | None = None  # set to stop, as SIGTERM does
    telemetry: TelemetrySink | None = None
    record: Path | None = None
    on_ready: asyncio.Future[Runtime] | None = None
    out: TextIO = field(default_factory=lambda: sys.stdout)
    notifier: Notifier | None = None
    driver: Driver | None = None  # a driver instance to start with (e.g. on a saved map)


async def run_car(config: Config, store: ParamStore, run: CarRun | None = None) -> int:
    """Drive until ``run.stop`` is set or a signal arrives; brakes first on the way out.

    Under systemd (``$NOTIFY_SOCKET``) it reports READY, STATUS and STOPPING and pings
    the watchdog while the control loop ticks (:mod:`carctl.daemon.monitor`).
    """
    run = run or CarRun()
    clock = run.clock or MonotonicClock()
    done = run.stop or asyncio.Event()
    notifier = run.notifier or Notifier.from_env()
    options = LiveOptions(
        hud=config.web.enabled,
        record=run.record,
        telemetry=run.telemetry,
        gamepad=run.gamepad,
        out=run.out,
        driver=run.driver,
    )
    stack = LiveStack(config, store, clock, options)
    runtime = stack.runtime
    monitor = ServiceMonitor(notifier, runtime, ready_timeout=config.service.ready_timeout)
    with stop_on_signals(done):
        try:
            await stack.start()
            s = config.safety
            stack.say(
                f"carctl run: LiDAR {config.lidar.host}:{config.lidar.port}, "
                f"VESC {config.vesc.port}; hold {s.manual_button.upper()} to drive by hand, "
                f"{s.autonomous_button.upper()} to let {runtime.driver.name} drive"
            )
            stack.add_service(monitor.run(), "systemd watchdog")
            if run.on_ready is not None:
                run.on_ready.set_result(runtime)
            await done.wait()
        finally:
            await stack.stop()  # brakes first; the watchdog pings stop with it
            monitor.stopping()
            notifier.close()
    return 0
