"""The simulator in real time through the real protocols.

The simulated car serves its fake Hokuyo (TCP, 127.0.0.1) and fake VESC (pty); unless
``devices_only``, carctl's own runtime connects to them exactly as it connects to the car's
devices. The run ends when the referee says so, or when SIGINT/SIGTERM arrives — and then
the runtime brakes before anything is torn down.
"""

from __future__ import annotations

import asyncio
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

from carctl.clock import Clock, MonotonicClock
from carctl.config import Config
from carctl.params import ParamStore
from carctl.runtime import Runtime
from carctl.sim.devices import SimulatedCar
from carctl.sim.laptimer import LapEvent
from carctl.sim.runner import Referee, RunResult, lap_line
from carctl.sim.telemetry import TelemetrySink, sample_forever, with_sim_truth
from carctl.sim.world import World
from carctl.tasks import cancel_and_wait, stop_on_signals
from carctl.telemetry import TelemetryFrame
from carctl.web.service import HudService, start_hud

STATUS_PERIOD = 1.0


def config_for_fakes(config: Config, car: SimulatedCar) -> Config:
    """The runtime's configuration with the devices pointing at the simulated car."""
    lidar = config.lidar.model_copy(update={"host": "127.0.0.1", "port": car.lidar.port})
    vesc = config.vesc.model_copy(update={"port": car.vesc_port})
    return config.model_copy(update={"lidar": lidar, "vesc": vesc})


async def run_protocol(
    world: World,
    config: Config,
    store: ParamStore,
    referee: Referee,
    *,
    autodrive: bool,
    devices_only: bool = False,
    until_done: bool = True,
    lidar_port: int = 0,
    status: bool = False,
    out: TextIO = sys.stdout,
    clock: Clock | None = None,
    on_ready: Callable[[SimulatedCar, Runtime | None], None] | None = None,
    stop: asyncio.Event | None = None,
    telemetry: TelemetrySink | None = None,
    hud: bool = False,
    record: Path | None = None,
) -> RunResult:
    """Run the simulated car (and, unless ``devices_only``, the runtime) in real time.

    Setting ``stop`` (or SIGINT/SIGTERM) ends the run like the referee does.
    """
    real_clock = clock or MonotonicClock()  # paces the world
    done = stop or asyncio.Event()

    def on_step(events: list[LapEvent]) -> None:
        for event in events:
            print(lap_line(event, world.timer.laps), file=out, flush=True)
        referee.check()
        if referee.done and until_done:
            done.set()

    car = SimulatedCar(world, real_clock, lidar_port=lidar_port, on_step=on_step)
    # The car's software runs on the simulated world's time, like the fake devices.
    sim_clock: Clock = car.device_clock
    runtime: Runtime | None = None
    printer: asyncio.Task[None] | None = None
    sampler: asyncio.Task[None] | None = None
    service: HudService | None = None
    with stop_on_signals(done):
        try:
            await car.start()
            print(f"LiDAR: {car.lidar_url}", file=out, flush=True)
            print(f"VESC: {car.vesc_port}", file=out, flush=True)
            if not devices_only:
                runtime = Runtime(
                    config_for_fakes(config, car), store, sim_clock, autodrive=autodrive
                )
                await runtime.start()
                if record is not None:
                    print(f"Recording: {runtime.recorder.start(record)}", file=out, flush=True)
            if runtime is not None:
                rt = runtime

                def frame() -> TelemetryFrame:
                    return with_sim_truth(rt.telemetry_frame(), world)

                if hud:
                    service = await start_hud(config, store, rt, sim_clock, frame)
                    print(f"HUD: {service.url}", file=out, flush=True)
                if telemetry is not None:
                    sampler = asyncio.create_task(
                        sample_forever(telemetry, frame, sim_clock), name="telemetry"
                    )
            if on_ready is not None:
                on_ready(car, runtime)
            if status:
                printer = asyncio.create_task(_print_status(world, runtime, out), name="status")
            await done.wait()
        finally:
            await cancel_and_wait(sampler)
            if telemetry is not None:
                if runtime is not None:  # the last row holds the end of the run
                    telemetry.sample(with_sim_truth(runtime.telemetry_frame(), world))
                telemetry.close()
            if runtime is not None:
                await runtime.stop()  # brakes first
            if service is not None:
                await service.close()
            await cancel_and_wait(printer)
            await car.stop()
    if not referee.ended:
        referee.ended = "stopped"
    return referee.result()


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
