"""Shutdown and the autodrive rule: SIGTERM at speed brakes first and stops the devices
within 200 ms; ``carctl run`` has no ``--autodrive`` and the runtime refuses it off the
simulator."""

from __future__ import annotations

import asyncio
import io
import os
import signal
import time
from pathlib import Path

import pytest

from carctl.cli import main
from carctl.clock import MonotonicClock
from carctl.config import Config
from carctl.errors import UsageError
from carctl.params import ParamStore
from carctl.runtime.control import CONTROL_DT
from carctl.runtime.loops import Runtime
from carctl.stack.car import CarRun, run_car
from tests.safety_rig import JITTER, Rig, record

SHUTDOWN_BUDGET = 0.2


@pytest.mark.realtime
async def test_sigterm_at_full_speed_brakes_first_then_stops_within_200_ms(
    tmp_path: Path,
) -> None:
    rig = Rig(tmp_path)
    await rig.car.start()
    try:
        config = rig.runtime_config()
        store = ParamStore()
        store.set("general.driver", "wf5")
        ready: asyncio.Future[Runtime] = asyncio.get_running_loop().create_future()
        task = asyncio.create_task(
            run_car(
                config,
                store,
                CarRun(gamepad=rig.gamepad(config), on_ready=ready, out=io.StringIO()),
            )
        )
        rig.runtime = await ready
        rig.watch(rig.runtime)
        await rig.drive(speed=3.5)  # the seed track's first straight tops out near 4 m/s
        mark = rig.mark()
        # The budget is the process's real time (time.monotonic), not the simulated world's
        # clock the car's software runs on, which pauses when this machine stalls.
        signalled = time.monotonic()
        os.kill(os.getpid(), signal.SIGTERM)
        assert await task == 0
        done = time.monotonic() - signalled
        await rig.brake_after(mark)
        brake = next(s for s in rig.sent if s.tick == rig.braked_tick and s.braking)
        seconds = brake.mono - signalled
        record(
            "SIGTERM at full speed", seconds, None, f"devices stopped after {done * 1000:.0f} ms"
        )
        assert seconds <= CONTROL_DT + JITTER
        assert done <= SHUTDOWN_BUDGET
        assert rig.car.vesc.demand.mode == "brake"  # the brake reached the VESC before close
        assert not rig.rt.vesc.connected and not rig.rt.lidar.connected
        await rig.rt.stop()  # twice is harmless
    finally:
        await rig.car.stop()


def test_carctl_run_has_no_autodrive(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["run", "--autodrive"])
    assert exc.value.code == 2
    assert "--autodrive" in capsys.readouterr().err


def test_runtime_refuses_autodrive_against_real_hardware() -> None:
    # The default configuration is the car's (LiDAR on 192.168.0.10): refused before any
    # device is touched.
    with pytest.raises(UsageError, match="simulator only"):
        Runtime(Config(), ParamStore(), MonotonicClock(), autodrive=True)
