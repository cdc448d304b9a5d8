"""``carctl run --record`` against the simulated car's fake devices (127.0.0.1, a pty):
the file from the start replays exactly, the gamepad's record button starts and stops
further recordings, and the HUD's switch does too."""

from __future__ import annotations

import asyncio
import io
from pathlib import Path

import aiohttp
import pytest

from carctl.clock import MonotonicClock
from carctl.config import Config
from carctl.hw.gamepad import EV_KEY, Gamepad, ScriptedSource, xbox_info
from carctl.params import ParamStore
from carctl.record import read_recording, schemas
from carctl.record.replay import replay
from carctl.runtime.loops import Runtime
from carctl.sim.devices import SimulatedCar
from carctl.sim.track import load_track
from carctl.sim.world import World
from carctl.stack.car import CarRun, run_car
from carctl.stack.simulated import config_for_fakes
from tests.ticks import ControlTicks

VIEW = 314  # the Xbox "view" button, the default gamepad.record_button


def view_held(rt: Runtime) -> bool:
    state = rt.gamepad.latest
    return state is not None and state.pressed("view")


@pytest.mark.realtime
async def test_run_records_from_cli_gamepad_and_hud(tmp_path: Path) -> None:
    base = Config.model_validate(
        {"paths": {"data_dir": str(tmp_path)}, "web": {"port": 0, "token": "run-token-1234"}}
    )
    world = World(load_track("seed"), base, seed=0)
    car = SimulatedCar(world, MonotonicClock())
    await car.start()
    cli_file = tmp_path / "cli.mcap"
    out = io.StringIO()
    try:
        config = config_for_fakes(base, car)
        clock = MonotonicClock()
        pad_src = ScriptedSource(xbox_info())
        pad = Gamepad(config.gamepad, clock, discover=lambda: [pad_src])
        stop = asyncio.Event()
        ready: asyncio.Future[Runtime] = asyncio.get_running_loop().create_future()
        task = asyncio.create_task(
            run_car(
                config,
                ParamStore(),
                CarRun(
                    clock=clock,
                    gamepad=pad,
                    stop=stop,
                    on_ready=ready,
                    out=out,
                    record=cli_file,
                ),
            )
        )
        rt = await asyncio.wait_for(ready, 20.0)
        ticks = ControlTicks(rt)
        assert rt.recorder.recording and f"Recording: {cli_file}" in out.getvalue()
        await ticks.until(lambda: rt.core.scan_steps > 30, within=10.0)
        pad_src.push((EV_KEY, VIEW, 1))  # toggles: the CLI's recording stops
        await ticks.until(lambda: not rt.recorder.recording)
        pad_src.push((EV_KEY, VIEW, 0))
        await ticks.until(lambda: not view_held(rt))  # released before the next press
        pad_src.push((EV_KEY, VIEW, 1))  # and a new one starts under data_dir
        await ticks.until(lambda: rt.recorder.recording)
        pad_src.push((EV_KEY, VIEW, 0))
        steps = rt.core.scan_steps
        await ticks.until(lambda: rt.core.scan_steps > steps + 20, within=10.0)

        hud = next(line for line in out.getvalue().splitlines() if line.startswith("HUD: "))
        origin = hud.removeprefix("HUD: ").split("/#")[0]
        auth = {"Authorization": "Bearer run-token-1234"}
        async with aiohttp.ClientSession() as session:
            async with session.post(f"{origin}/api/record", json={"action": "stop"}) as r:
                assert r.status == 401
            async with session.post(
                f"{origin}/api/record", json={"action": "stop"}, headers=auth
            ) as r:
                assert r.status == 200 and (await r.json())["record"]["recording"] is False
            assert not rt.recorder.recording
        stop.set()
        assert await asyncio.wait_for(task, 20.0) == 0
    finally:
        await car.stop()

    first = read_recording(cli_file)
    assert first.complete and len(first.steps) > 30
    assert first.counts[schemas.GAMEPAD] >= 1 and first.counts[schemas.VESC] > 10
    assert first.metadata["carctl"]["driver_fresh"] == "true"
    report = replay(first, config.car)
    assert report.identical and report.compared == len(first.steps)

    later = sorted((tmp_path / "recordings").glob("run-*.mcap"))
    assert len(later) == 1
    second = read_recording(later[0])
    assert second.complete and len(second.steps) > 20 and second.snapshot is not None
    assert second.metadata["carctl"]["driver_fresh"] == "false"
    assert any("mid-run" in note for note in replay(second, config.car).notes)
