"""Fault injection through the simulator in real time: every fault brakes within its bound,
never moves again without a fresh dead-man press, and the stack recovers by itself.

Run with ``CARCTL_SAFETY_TABLE=FILE`` to collect the measured reaction times (README
"Safety"). Bounds: one control tick for a released dead-man and for exceptions, asserted
as a tick count, which is exact however late a loaded machine wakes the loop; for stale
inputs, no tick drives with an input older than its limit (exact) and the brake comes
within the limit plus a tick, where ``JITTER`` covers a stalled loop.
"""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import pytest

from carctl.messages import DriveRequest, Scan
from carctl.params import LiveParams
from carctl.pipeline.base import VehicleEstimate
from carctl.runtime.control import CONTROL_DT
from tests.safety_rig import JITTER, Rig, base_config, record

pytestmark = pytest.mark.realtime  # the whole stack against the simulated car in real time
SCAN_AGE = 0.1
VESC_AGE = 0.2


async def recovers(rig: Rig) -> None:
    """Inputs back, button still held: braked. Released and pressed again: drives."""
    await rig.until(lambda: "press the dead-man again" in rig.rt.status.reason)
    await rig.stays_braked()
    await rig.resume("rb")


async def test_deadman_release_brakes_on_the_next_tick(tmp_path: Path) -> None:
    async with Rig(tmp_path) as rig:
        await rig.drive()
        marks = rig.mark_pad(lambda s: not s.pressed("rb"))
        rig.button("rb", False)
        await rig.until(lambda: bool(marks))
        mark = marks[0]
        seconds, ticks = await rig.brake_after(mark)
        record("Dead-man (RB) released", seconds, ticks, "from the pad's release event")
        assert ticks == 1
        assert rig.rt.status.mode == "LOCKED"
        await rig.press("rb")
        await rig.until(lambda: rig.moved_since(mark[0]))


async def test_hud_heartbeat_stop_brakes_at_expiry(tmp_path: Path) -> None:
    async with Rig(tmp_path, pad=False) as rig:
        hb = rig.rt.heartbeat
        beating = True

        async def browser() -> None:
            while beating:
                hb.beat("browser", rig.clock.now())
                await rig.clock.sleep(0.05)  # a browser's 20 Hz, on the car's clock

        await rig.until(lambda: rig.rt.status.reason.startswith("ready"))
        task = asyncio.create_task(browser())
        await rig.until(lambda: rig.world.state.speed > 2.0, within=10.0)
        assert rig.rt.status.mode == "AUTONOMOUS" and rig.rt.status.reason == "hud"
        assert not hb.beat("second browser", rig.clock.now())  # one client at a time
        beating = False
        await task
        last = hb.age(rig.clock.now())
        beat_at = rig.clock.now() - last
        # The expiry's brake, not one of a LiDAR stall on a loaded machine (latched).
        seconds, _ = await rig.brake_after((beat_at, 0), cause=lambda s: s.fault == "")
        record("HUD heartbeat stops", seconds, None, "from the last beat (expiry 200 ms)")
        assert hb.expiry <= seconds <= hb.expiry + CONTROL_DT + JITTER


@pytest.mark.parametrize("fault", ["killed", "silent", "garbage"])
async def test_lidar_faults_brake_within_the_scan_age(
    tmp_path: Path, fault: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    async with Rig(tmp_path) as rig:
        await rig.drive()
        lidar = rig.car.lidar
        mark = rig.mark()
        if fault == "killed":
            stopping = asyncio.create_task(lidar.stop())
        else:
            reply = (lambda *a: b"") if fault == "silent" else (lambda *a: b"\x00\xffJUNK\n" * 40)
            monkeypatch.setattr(lidar, "_scan_reply", reply)
        seconds, ticks = await rig.brake_after(mark)
        what = {"killed": "TCP server killed", "silent": "open but silent", "garbage": "garbage"}
        record(f"LiDAR {what[fault]}", seconds, ticks)
        assert seconds <= SCAN_AGE + CONTROL_DT + JITTER
        assert not rig.drove_stale(mark[0], SCAN_AGE, VESC_AGE)
        assert "LiDAR" in rig.brake_fault
        if fault == "killed":
            await stopping
            await rig.ticks(30)  # the sensor stays away for 30 control ticks
            await lidar.start()  # and comes back on the same address
        else:
            await rig.ticks(30)
            monkeypatch.undo()
        await recovers(rig)


async def test_vesc_pty_closed_brakes_and_recovers(tmp_path: Path) -> None:
    async with Rig(tmp_path) as rig:
        await rig.drive()
        mark = rig.mark()
        await rig.car.vesc.stop()
        seconds, ticks = await rig.brake_after(mark)
        record("VESC pty closed", seconds, ticks, "decision; the port is gone")
        assert seconds <= VESC_AGE + CONTROL_DT + JITTER
        assert not rig.drove_stale(mark[0], SCAN_AGE, VESC_AGE)
        assert "VESC" in rig.brake_fault
        await rig.ticks(20)
        await rig.car.vesc.start()  # replugged: the link points at the new pty
        await rig.until(lambda: rig.rt.vesc.connected)
        await recovers(rig)


async def test_vesc_fault_code_brakes(tmp_path: Path) -> None:
    async with Rig(tmp_path) as rig:
        await rig.drive()
        mark = rig.mark()
        rig.car.vesc.fault = 2  # over-current, say
        seconds, ticks = await rig.brake_after(mark)
        record("VESC fault code", seconds, ticks, "one 50 Hz poll + a tick")
        assert seconds <= VESC_AGE + CONTROL_DT + JITTER
        assert "VESC fault" in rig.brake_fault
        rig.car.vesc.fault = 0
        await recovers(rig)


async def test_gamepad_enodev_while_held_brakes_and_latches(tmp_path: Path) -> None:
    async with Rig(tmp_path) as rig:
        await rig.until(lambda: "waiting" not in rig.rt.status.reason)
        await rig.press("lb")
        rig.throttle(1.0)
        await rig.until(lambda: rig.rt.status.mode == "MANUAL" and rig.world.state.speed > 1.0)
        marks = rig.mark_pad(lambda s: not s.connected)
        rig.pad.disconnect()
        await rig.until(lambda: bool(marks))
        mark = marks[0]
        seconds, ticks = await rig.brake_after(mark)
        record("Gamepad ENODEV while held", seconds, ticks, "from the removal")
        assert ticks == 1
        assert rig.brake_fault.startswith("gamepad lost")
        await rig.stays_braked(30)
        rig.plug_in()  # the pad comes back: ready, but nothing held
        await rig.until(lambda: rig.rt.gamepad.connected)
        await rig.stays_braked(20)
        await rig.resume("rb")


async def test_battery_sag_below_cut_off(tmp_path: Path) -> None:
    config = base_config(battery_filter=0.05, battery_sustain=0.1)
    async with Rig(tmp_path, config=config) as rig:
        await rig.drive()
        mark = rig.mark()
        rig.car.vesc.battery.soc = 0.0  # an empty pack: 3.0 V/cell
        seconds, ticks = await rig.brake_after(mark)
        record("Battery below cut-off", seconds, ticks, "filter 50 ms, sustain 100 ms here")
        assert seconds <= 0.1 + 0.05 * 4 + 0.02 + CONTROL_DT + JITTER
        await rig.until(lambda: rig.rt.supervisor.battery.cutoff)
        await rig.press("rb")
        await rig.until(lambda: rig.rt.status.reason == "battery at cut-off: autonomous refused")
        await rig.ticks(20)
        assert not rig.moved_after_brake()
        rig.button("rb", False)
        rig.throttle(1.0)
        await rig.resume("lb")
        await rig.ticks(60)
        since = [s.speed for s in rig.sent if s.tick >= rig.braked_tick]
        assert 0.0 < max(since) <= config.safety.crawl_speed + 1e-6


@pytest.mark.parametrize("fault", ["exception", "nan"])
async def test_driver_exception_or_nan_brakes_on_the_next_tick(tmp_path: Path, fault: str) -> None:
    async with Rig(tmp_path) as rig:
        await rig.drive()
        driver = rig.rt.driver
        real_step = driver.step
        marks: list[tuple[float, int]] = []

        def faulty(scan: Scan, params: LiveParams, est: VehicleEstimate) -> DriveRequest:
            driver.step = real_step  # type: ignore[method-assign]
            marks.append(rig.mark())
            if fault == "exception":
                raise ZeroDivisionError("injected")
            return DriveRequest(math.nan, 0.1, rig.clock.now())

        driver.step = faulty  # type: ignore[method-assign,assignment]
        await rig.until(lambda: bool(marks))
        seconds, ticks = await rig.brake_after(marks[0])
        name = "Exception in the driver" if fault == "exception" else "NaN in a request"
        record(name, seconds, ticks)
        assert ticks == 1
        assert ("pipeline" if fault == "exception" else "non-finite") in rig.brake_fault
        await recovers(rig)
