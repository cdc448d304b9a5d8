"""``carctl run``: the car's own process on the real LiDAR, VESC and gamepad.

There is no ``--autodrive`` here (safety rule 4): motor power needs a held dead-man. On
SIGTERM / SIGINT, or when anything in the run fails, the runtime brakes before any device
is torn down (:meth:`carctl.runtime.Runtime.stop`).
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from datetime import datetime
from pathlib import Path
from typing import TextIO

from carctl.clock import Clock, MonotonicClock
from carctl.config import Config, load_config
from carctl.daemon.monitor import ServiceMonitor
from carctl.daemon.notify import Notifier
from carctl.hw.gamepad import Gamepad
from carctl.params import ParamStore
from carctl.runtime import Runtime
from carctl.sim.telemetry import TelemetrySink, sample_forever
from carctl.tasks import cancel_and_wait, stop_on_signals
from carctl.web.service import HudService, start_hud


async def run_car(
    config: Config,
    store: ParamStore,
    *,
    clock: Clock | None = None,
    gamepad: Gamepad | None = None,
    stop: asyncio.Event | None = None,
    telemetry: TelemetrySink | None = None,
    on_ready: asyncio.Future[Runtime] | None = None,
    out: TextIO = sys.stdout,
    notifier: Notifier | None = None,
    record: Path | None = None,
) -> int:
    """Drive until ``stop`` is set or a signal arrives; brakes first on the way out.

    Under systemd (``$NOTIFY_SOCKET``) it reports READY, STATUS and STOPPING and pings
    the watchdog while the control loop ticks (:mod:`carctl.daemon.monitor`).
    """
    clock = clock or MonotonicClock()
    done = stop or asyncio.Event()
    notifier = notifier or Notifier.from_env()
    runtime = Runtime(config, store, clock, gamepad=gamepad)
    monitor = ServiceMonitor(notifier, runtime, ready_timeout=config.service.ready_timeout)
    watchdog: asyncio.Task[None] | None = None
    sampler: asyncio.Task[None] | None = None
    hud: HudService | None = None
    with stop_on_signals(done):
        try:
            await runtime.start()
            if record is not None:
                print(f"Recording: {runtime.recorder.start(record)}", file=out, flush=True)
            s = config.safety
            print(
                f"carctl run: LiDAR {config.lidar.host}:{config.lidar.port}, "
                f"VESC {config.vesc.port}; hold {s.manual_button.upper()} to drive by hand, "
                f"{s.autonomous_button.upper()} to let {runtime.driver.name} drive",
                file=out,
                flush=True,
            )
            if config.web.enabled:
                hud = await start_hud(config, store, runtime, clock)
                print(f"HUD: {hud.url}", file=out, flush=True)
            if telemetry is not None:
                sampler = asyncio.create_task(
                    sample_forever(telemetry, runtime.telemetry_frame, clock), name="telemetry"
                )
            watchdog = asyncio.create_task(monitor.run(), name="systemd watchdog")
            if on_ready is not None:
                on_ready.set_result(runtime)
            await done.wait()
        finally:
            await cancel_and_wait(watchdog)  # the loop is about to stop: no more pings
            await runtime.stop()  # brakes first, then the devices
            monitor.stopping()
            if hud is not None:
                await hud.close()
            await cancel_and_wait(sampler)
            if telemetry is not None:
                telemetry.sample(runtime.telemetry_frame())
                telemetry.close()
            notifier.close()
    return 0


def cmd_run(args: argparse.Namespace, store: ParamStore, config: Config | None = None) -> int:
    config = config or load_config(args.config)
    sink = TelemetrySink(config, args.telemetry, datetime.now()) if args.telemetry else None
    return asyncio.run(run_car(config, store, telemetry=sink, record=args.record))
