"""The simulator in real time through the real protocols.

The simulated car serves its fake Hokuyo (TCP, 127.0.0.1) and fake VESC (pty); unless
``devices_only``, the car's own stack (:class:`carctl.stack.live.LiveStack`, as on the car)
connects to them exactly as it connects to the car's devices. The run ends when the
referee says so, or when SIGINT/SIGTERM arrives — and then the stack brakes before
anything is torn down.
"""

from __future__ import annotations

import asyncio
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from carctl.clock import Clock, MonotonicClock
from carctl.config import Config
from carctl.params import ParamStore
from carctl.pipeline.base import Driver
from carctl.runtime.loops import Runtime
from carctl.sim.devices import SimulatedCar, SimulatedField
from carctl.sim.field import Field
from carctl.sim.laptimer import LapEvent
from carctl.sim.runner import Referee, RunResult, lap_line
from carctl.sim.truth import with_sim_truth
from carctl.sim.world import World
from carctl.stack.live import LiveOptions, LiveStack
from carctl.stack.trips import TripWatch
from carctl.tasks import cancel_and_wait, stop_on_signals
from carctl.telemetry.sink import TelemetrySink

STATUS_PERIOD = 1.0

ReadyHook = Callable[[SimulatedCar | None, Runtime | None], None]


@dataclass
class RealTimeOptions:
    """How a real-time simulated run is served and when it ends."""

    autodrive: bool = False  # the simulator holds the dead-man
    devices_only: bool = False  # no controller of ours: another stack drives
    until_done: bool = True  # end when the referee ends the run (else: on a signal)
    lidar_port: int = 0
    status: bool = False  # a status line every second
    hud: bool = False
    record: Path | None = None
    telemetry: TelemetrySink | None = None
    out: TextIO = field(default_factory=lambda: sys.stdout)
    clock: Clock | None = None  # paces the world (default: monotonic)
    on_ready: ReadyHook | None = None
    stop: asyncio.Event | None = None  # set to end the run like the referee does
    driver: Driver | None = None  # a driver instance to start with (e.g. on a saved map)


def config_for_fakes(config: Config, car: SimulatedCar) -> Config:
    """The runtime's configuration with the devices pointing at the simulated car."""
    return config_for_devices(config, car.lidar.port, car.vesc_port)


def config_for_devices(config: Config, lidar_port: int, vesc_port: str) -> Config:
    """The runtime's configuration with the LiDAR at 127.0.0.1:``lidar_port`` and the
    VESC at ``vesc_port``."""
    lidar = config.lidar.model_copy(update={"host": "127.0.0.1", "port": lidar_port})
    vesc = config.vesc.model_copy(update={"port": vesc_port})
    return config.model_copy(update={"lidar": lidar, "vesc": vesc})


def _live_options(opts: RealTimeOptions, world: World) -> LiveOptions:
    return LiveOptions(
        autodrive=opts.autodrive,
        hud=opts.hud,
        record=opts.record,
        telemetry=opts.telemetry,
        frame=lambda rt: lambda: with_sim_truth(rt.telemetry_frame(), world),
        out=opts.out,
        driver=opts.driver,
    )


async def run_protocol(
    world: World, config: Config, store: ParamStore, referee: Referee, opts: RealTimeOptions
) -> RunResult:
    """Run the simulated car (and, unless ``devices_only``, the car's stack) in real time."""
    out = opts.out
    done = opts.stop or asyncio.Event()
    watch: TripWatch | None = None

    def on_step(events: list[LapEvent]) -> None:
        for event in events:
            print(lap_line(event, world.timer.laps), file=out, flush=True)
        if watch is not None:
            watch.look()
        referee.check()
        if referee.done and opts.until_done:
            done.set()

    car = SimulatedCar(
        world, opts.clock or MonotonicClock(), lidar_port=opts.lidar_port, on_step=on_step
    )
    stack: LiveStack | None = None
    printer: asyncio.Task[None] | None = None
    with stop_on_signals(done):
        try:
            await car.start()
            print(f"LiDAR: {car.lidar_url}", file=out, flush=True)
            print(f"VESC: {car.vesc_port}", file=out, flush=True)
            if not opts.devices_only:
                # The car's software runs on the simulated world's time, like the fakes.
                fakes = config_for_fakes(config, car)
                stack = LiveStack(fakes, store, car.device_clock, _live_options(opts, world))
                watch = TripWatch(stack.runtime.core.events, world)
                await stack.start()
            runtime = stack.runtime if stack is not None else None
            if opts.on_ready is not None:
                opts.on_ready(car, runtime)
            if opts.status:
                printer = asyncio.create_task(_print_status(world, runtime, out), name="status")
            await done.wait()
        finally:
            if stack is not None:
                await stack.stop()  # brakes first
            await cancel_and_wait(printer)
            await car.stop()
    if not referee.ended:
        referee.ended = "stopped"
    result = referee.result()
    if watch is not None:
        result.safety_trips = watch.to_json()
    return result


async def _print_status(world: World, runtime: Runtime | None, out: TextIO) -> None:
    while True:
        await asyncio.sleep(STATUS_PERIOD)
        s = world.state
        mode = f"{runtime.status.mode} ({runtime.status.reason})" if runtime else "no controller"
        lap_t = world.timer.current_lap_time(world.time)
        print(
            f"t={world.time:7.1f} s  v={s.speed:5.2f} m/s  steer={s.steering:+.3f} rad  "
            f"lap {len(world.timer.laps) + 1}: {lap_t:5.1f} s  {mode}",
            file=out,
            flush=True,
        )


async def run_field_devices(field: Field, referee: Referee, opts: RealTimeOptions) -> RunResult:
    """Serve every car of ``field`` (its own fake LiDAR and VESC each) in real time for
    controllers in other processes, until car 1's referee ends the run or a signal."""
    out = opts.out
    done = opts.stop or asyncio.Event()

    def on_step(events: list[list[LapEvent]]) -> None:
        for event in events[0]:
            print(lap_line(event, field.worlds[0].timer.laps), file=out, flush=True)
        referee.check()
        if referee.done and opts.until_done:
            done.set()

    sim = SimulatedField(field, opts.clock or MonotonicClock(), lidar_port=opts.lidar_port,
                         on_step=on_step)  # fmt: skip
    printer: asyncio.Task[None] | None = None
    with stop_on_signals(done):
        try:
            await sim.start()
            for name, car in zip(field.names, sim.cars, strict=True):
                print(f"{name} LiDAR: {car.lidar_url}", file=out, flush=True)
                print(f"{name} VESC: {car.vesc_port}", file=out, flush=True)
            if opts.status:
                printer = asyncio.create_task(
                    _print_status(field.worlds[0], None, out), name="status"
                )
            await done.wait()
        finally:
            await cancel_and_wait(printer)
            await sim.stop()
    if not referee.ended:
        referee.ended = "stopped"
    result = referee.result()
    result.field_figures = field.scoreboard.to_json()
    return result


async def run_drive_only(config: Config, store: ParamStore, opts: RealTimeOptions) -> int:
    """The car's stack alone, in real time on the monotonic clock, against devices that
    another process serves (``config`` points at them), until a signal; with autodrive
    only on loopback (the runtime refuses it otherwise). Returns the supervisor's trips."""
    done = opts.stop or asyncio.Event()
    live = LiveOptions(
        autodrive=opts.autodrive, hud=opts.hud, record=opts.record, telemetry=opts.telemetry,
        out=opts.out, driver=opts.driver,
    )  # fmt: skip
    stack = LiveStack(config, store, opts.clock or MonotonicClock(), live)
    with stop_on_signals(done):
        try:
            await stack.start()
            if opts.on_ready is not None:
                opts.on_ready(None, stack.runtime)
            await done.wait()
        finally:
            await stack.stop()
    return sum(1 for e in stack.runtime.core.events.since(0) if e.trips)
