"""``carctl doctor``: one line per device saying whether it answers, and what to fix if not.

It uses the car's own drivers, so a green line means the very code that drives the car
can talk to the device (or to the simulator's fakes).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from typing import TextIO

from carctl.clock import Clock, MonotonicClock
from carctl.config import Config
from carctl.hw.gamepad import Discover, Gamepad, GamepadMapper, choose_profile, evdev_sources
from carctl.hw.hokuyo import HokuyoClient
from carctl.hw.vesc import VescClient

OK, WARN, FAIL = "OK  ", "WARN", "FAIL"


async def _until(pred: Callable[[], bool], within: float) -> None:
    """Wait until ``pred()`` holds (polled: it spans two drivers' state); else TimeoutError."""
    for _ in range(int(within / 0.01) + 1):
        if pred():
            return
        await asyncio.sleep(0.01)
    raise TimeoutError


def _line(out: TextIO, device: str, verdict: str, text: str, fix: str = "") -> None:
    out.write(f"{device:<8} {verdict} {text}\n")
    if fix:
        out.write(f"{'':<8}      fix: {fix}\n")


async def check_lidar(config: Config, out: TextIO, clock: Clock, window: float) -> bool:
    cfg = config.lidar
    where = f"tcp://{cfg.host}:{cfg.port}"
    client = HokuyoClient(cfg.host, cfg.port, clock, backoff_initial=60.0, connect_timeout=1.5)
    await client.start()
    try:
        await _until(lambda: client.stats.scans > 0 or bool(client.last_error), 2.5)
        if client.last_error:
            raise TimeoutError
        async with asyncio.timeout(1.0):
            first = await client.next_scan()
        n0 = client.stats.scans
        await asyncio.sleep(window)
        last = client.latest
    except TimeoutError:
        error = client.last_error or "no scan within 2.5 s"
        fix = (
            f"power the sensor, check the Ethernet cable and that this computer has an "
            f"address on the sensor's subnet; [lidar] host/port in config.toml ({where})"
        )
        if "Status" in error or "Fault" in error:
            fix = "the sensor refused to measure: power-cycle it; persistent 5x codes = service"
        _line(out, "LiDAR", FAIL, f"{where}: {error}", fix)
        return False
    finally:
        await client.stop()
    params, version = client.params, client.version
    assert params is not None and last is not None
    scans = client.stats.scans - n0
    elapsed = last.stamp - first.stamp
    rate = scans / elapsed if elapsed > 0 else 0.0
    fov = math.degrees(params.step_angle(params.amax) - params.step_angle(params.amin))
    product = version.product if version else params.model
    text = (
        f"{where} {product} (fw {version.firmware if version else '?'}), "
        f"{params.amax - params.amin + 1} steps over {fov:.0f}°, "
        f"{params.dmin / 1000:.2f}–{params.dmax / 1000:.1f} m, {rate:.1f} Hz "
        f"(PP says {params.scan_rate:.1f})"
    )
    if rate < 0.8 * params.scan_rate:
        _line(out, "LiDAR", WARN, text, "scans arrive slowly: check the link speed and CPU load")
    else:
        _line(out, "LiDAR", OK, text)
    return True


async def check_vesc(config: Config, out: TextIO, clock: Clock) -> bool:
    port = config.vesc.port
    client = VescClient(port, clock, config.car, baudrate=config.vesc.baudrate, backoff_initial=60)
    await client.start()
    try:
        await _until(lambda: client.latest is not None or bool(client.last_error), 2.0)
        state = client.latest
        if state is None:
            raise TimeoutError
    except TimeoutError:
        error = client.last_error or "no reply within 2 s"
        if "UnsupportedFirmware" in error:
            fix = "flash a supported VESC firmware (2.x or >= 3.07) with VESC Tool"
        else:
            fix = (
                f"is the FOCBOX powered and plugged in? look for /dev/ttyACM* (USB 0483:5740), "
                f"install the udev rule, check [vesc] port in config.toml ({port})"
            )
        _line(out, "VESC", FAIL, f"{port}: {error}", fix)
        return False
    finally:
        await client.close()
    text = f"{port} firmware {client.firmware}, v_in {state.v_in:.1f} V, fault {state.fault_name}"
    if state.fault:
        _line(out, "VESC", FAIL, text, "clear the fault's cause (see VESC Tool) and power-cycle")
        return False
    _line(out, "VESC", OK, text)
    return True


async def check_gamepad(
    config: Config, out: TextIO, clock: Clock, discover: Discover, window: float
) -> bool:
    pad = Gamepad(config.gamepad, clock, discover)
    src = pad.find()
    if src is None:
        wanted = f" named {config.gamepad.name!r}" if config.gamepad.name else ""
        _line(
            out,
            "Gamepad",
            FAIL,
            f"no gamepad{wanted} found",
            "pair it (bluetoothctl) or plug it in; the user needs read access to "
            "/dev/input/event* (group 'input'); check [gamepad] name in config.toml",
        )
        return False
    try:
        info = src.info
        profile = choose_profile(info, config.gamepad.profile)
        mapper = GamepadMapper(info, profile, config.gamepad.dead_zone)
        try:
            async with asyncio.timeout(window):
                while True:
                    for event in await src.read():
                        mapper.handle(event)
        except TimeoutError:
            pass  # the watch window is over: what was pressed in it is in the mapper
        except OSError as exc:
            _line(out, "Gamepad", FAIL, f"{info.name}: {exc}", "reconnect the pad")
            return False
    finally:
        src.close()
    held = ", ".join(sorted(mapper.state(clock.now()).buttons)) or "none"
    _line(
        out,
        "Gamepad",
        OK,
        f"{info.name}, profile {profile.name}, {mapper.events} events in {window:.1f} s, "
        f"buttons held: {held} (press one while this runs to see it live)",
    )
    return True


async def run_doctor(
    config: Config,
    out: TextIO,
    *,
    clock: Clock | None = None,
    gamepad_discover: Discover = evdev_sources,
    window: float = 0.5,
) -> int:
    """Check every device; 0 when all answer, 1 when any needs fixing."""
    clk = clock or MonotonicClock()
    results = await asyncio.gather(
        check_lidar(config, out, clk, window),
        check_vesc(config, out, clk),
        check_gamepad(config, out, clk, gamepad_discover, window),
    )
    return 0 if all(results) else 1
