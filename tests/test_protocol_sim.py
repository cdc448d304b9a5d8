"""The simulator through the real protocols: carctl's own Hokuyo and VESC clients drive
the simulated car via the fake devices on 127.0.0.1 and a pty, in real time."""

from __future__ import annotations

import asyncio
import contextlib
import io
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import pytest

from carctl.clock import MonotonicClock
from carctl.config import Config
from carctl.params import ParamStore
from carctl.runtime.loops import Runtime
from carctl.sim.devices import SimulatedCar
from carctl.sim.runner import Referee, RunResult
from carctl.sim.track import load_track
from carctl.sim.world import World
from carctl.stack.fast import FastStack
from carctl.stack.simulated import RealTimeOptions, config_for_fakes, run_protocol
from carctl.telemetry.sink import TelemetrySink
from tests.ticks import ControlTicks

pytestmark = pytest.mark.realtime
CFG = Config()


def _store(driver: str) -> ParamStore:
    store = ParamStore()
    store.set("general.driver", driver)
    return store


async def test_protocol_lap_matches_fast_mode(tmp_path: Path) -> None:
    # The 3 % figure is measured by bench/protocol_laps.py on an idle machine; here a
    # loaded CI machine only has to show the same car on the same pace.
    track = load_track("seed")
    fast_world = World(track, CFG, seed=0)
    store = _store("wf5")
    fast = FastStack(fast_world, CFG, store).run(1, track_name="seed")

    world = World(track, CFG, seed=0)
    referee = Referee(world, 1, track_name="seed", driver_name="wf5")
    out = io.StringIO()
    csv = tmp_path / "protocol.csv"
    sink = TelemetrySink(CFG, csv, datetime.now())
    real = await run_protocol(
        world, CFG, _store("wf5"), referee, RealTimeOptions(autodrive=True, out=out, telemetry=sink)
    )
    assert "LiDAR: tcp://127.0.0.1:" in out.getvalue()
    assert "VESC: /dev/pts/" in out.getvalue()
    assert fast.completed == real.completed == 1
    assert real.crashes == 0
    # Telemetry came from the runtime (commands, VESC readings) plus the simulator's truth.
    lines = csv.read_text().splitlines()
    header = lines[0].split(";")
    safety = {line.split(";")[header.index("Safety")] for line in lines[1:]}
    assert real.laps[0] == pytest.approx(fast.laps[0], rel=0.10), safety
    last = dict(zip(header, lines[-1].split(";"), strict=True))
    assert len(lines) > real.sim_time_s / 0.05 * 0.9
    assert last["Lap"] == "1" and float(last["VIn"]) > 10.0
    assert any(line.split(";")[header.index("DriveMode")] == "AUTONOMOUS" for line in lines[1:])


async def test_devices_only_serves_an_outside_controller_and_it_brakes_on_stop() -> None:
    world = World(load_track("seed"), CFG, seed=1)
    referee = Referee(world, 1, track_name="seed", driver_name="outside")
    stop = asyncio.Event()
    ready: asyncio.Future[SimulatedCar] = asyncio.get_running_loop().create_future()
    task = asyncio.create_task(
        run_protocol(
            world,
            CFG,
            ParamStore(),
            referee,
            RealTimeOptions(
                autodrive=True,
                devices_only=True,
                until_done=False,
                out=io.StringIO(),
                stop=stop,
                on_ready=lambda car, runtime: ready.set_result(car),
            ),
        )
    )
    car = await ready
    clock = MonotonicClock()
    # An outside controller: carctl's runtime as `carctl run` would start it, configured
    # with the addresses the simulator printed.
    outside = Runtime(config_for_fakes(CFG, car), _store("wf5"), clock, autodrive=True)
    ticks = ControlTicks(outside)
    await outside.start()
    try:
        # Across a real clock a loaded machine can stall a scan past its age limit for a
        # tick; what counts is that the outside controller drove the car.
        seen: set[tuple[str, str]] = set()

        def gone_2_m() -> bool:
            seen.add((outside.status.mode, outside.status.reason))
            return world.distance > 2.0

        with contextlib.suppress(TimeoutError):
            await ticks.until(gone_2_m, within=10.0)
        assert world.distance > 2.0, f"{world.distance:.2f} m; modes and reasons: {seen}"
        assert "AUTONOMOUS" in {mode for mode, _ in seen}
    finally:
        await outside.stop()
    assert car.vesc.demand.mode == "brake"  # the brake went out before the devices closed
    await outside.stop()  # twice is harmless
    stop.set()
    result = await task
    assert result.ended == "stopped" and result.crashes == 0


@dataclass
class Running:
    """A protocol-mode run in the background, stopped by setting ``stop``."""

    world: World
    car: SimulatedCar
    runtime: Runtime
    stop: asyncio.Event
    task: asyncio.Task[RunResult]

    async def finish(self) -> RunResult:
        self.stop.set()
        return await self.task


async def start_run(
    config: Config, *, seed: int, autodrive: bool, out: io.StringIO | None = None, **kw: Any
) -> Running:
    """Start the simulated car with carctl's runtime against it; return once it is up."""
    world = World(load_track("seed"), config, seed=seed)
    referee = Referee(world, 1, track_name="seed", driver_name="wf5")
    stop = asyncio.Event()
    ready: asyncio.Future[tuple[SimulatedCar, Runtime]] = asyncio.get_running_loop().create_future()

    def on_ready(car: SimulatedCar, runtime: Runtime | None) -> None:
        assert runtime is not None
        ready.set_result((car, runtime))

    task = asyncio.create_task(
        run_protocol(
            world,
            config,
            _store("wf5"),
            referee,
            RealTimeOptions(
                autodrive=autodrive,
                until_done=False,
                out=out or io.StringIO(),
                stop=stop,
                on_ready=on_ready,
                **kw,
            ),
        )
    )
    car, runtime = await ready
    return Running(world, car, runtime, stop, task)


async def test_lost_lidar_brakes_within_a_scan_age_and_a_tick() -> None:
    run = await start_run(CFG, seed=2, autodrive=True)
    ticks = ControlTicks(run.runtime)
    await ticks.until(lambda: run.world.distance > 1.0, within=10.0)
    assert run.runtime.status.mode == "AUTONOMOUS"
    await run.car.lidar.stop()  # the sensor's server dies
    # The bound is on the car's clock (the world's): 100 ms of it, then the next tick.
    deadline = run.world.time + 0.1
    await ticks.until(lambda: run.world.time >= deadline)
    await ticks.wait(1)
    assert run.runtime.status.mode == "LOCKED" and "LiDAR" in run.runtime.status.reason
    # The brake frame still has to cross the pty to the fake VESC: within two more ticks.
    braked_at = ticks.count
    await ticks.until(lambda: run.car.vesc.demand.mode == "brake")
    assert ticks.count - braked_at <= 2
    await run.finish()


async def test_sim_serves_the_hud_and_drives_only_while_hold_to_drive_is_held() -> None:
    import re

    import aiohttp

    config = CFG.model_copy(update={"web": CFG.web.model_copy(update={"port": 0})})
    out = io.StringIO()
    run = await start_run(config, seed=3, autodrive=False, out=out, hud=True)
    runtime, world = run.runtime, run.world
    match = re.search(r"HUD: (http://127\.0\.0\.1:\d+)/#token=(\S+)", out.getvalue())
    assert match, out.getvalue()
    base, token = match.group(1), match.group(2)
    ticks = ControlTicks(runtime)
    try:
        async with aiohttp.ClientSession() as http:
            async with http.get(base + "/") as page:
                assert page.status == 200
            await ticks.wait(50)  # half a second of ticks: nobody holds, the car stands
            assert runtime.status.mode == "LOCKED" and world.distance < 0.05
            async with http.ws_connect(base + "/ws", headers={"Origin": base}) as ws:
                async with asyncio.timeout(10.0):
                    while world.distance <= 1.0:  # hold: a browser beats at 20 Hz
                        await ws.send_json({"type": "deadman", "held": True, "token": token})
                        await asyncio.sleep(0.05)
                assert runtime.status.mode == "AUTONOMOUS", runtime.status
                await ws.send_json({"type": "deadman", "held": False, "token": token})
                await ws.send_json({"type": "ping"})
                async with asyncio.timeout(3.0):  # messages are handled in order
                    while (await ws.receive_json())["type"] != "pong":
                        pass
                await ticks.wait(1)  # the release reached the server: the next tick brakes
                assert runtime.status.mode == "LOCKED"
                released_at = ticks.count  # and its frame crosses the pty within two more
                await ticks.until(lambda: run.car.vesc.demand.mode == "brake")
                assert ticks.count - released_at <= 2
    finally:
        await run.finish()


async def test_the_hud_closes_with_the_run() -> None:
    import re

    import aiohttp

    config = CFG.model_copy(update={"web": CFG.web.model_copy(update={"port": 0})})
    out = io.StringIO()
    run = await start_run(config, seed=4, autodrive=False, out=out, hud=True)
    match = re.search(r"HUD: (http://127\.0\.0\.1:\d+)/", out.getvalue())
    assert match, out.getvalue()
    async with aiohttp.ClientSession() as http:
        async with http.get(match.group(1) + "/") as page:
            assert page.status == 200
        await run.finish()
        with pytest.raises(aiohttp.ClientConnectionError):
            async with http.get(match.group(1) + "/"):
                pass  # nothing listens any more
