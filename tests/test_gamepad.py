"""Gamepad mapping from recorded event sequences, discovery, disconnect and re-discovery."""

from __future__ import annotations

import asyncio
import os
import struct

import pytest

from carctl.clock import MonotonicClock
from carctl.config import GamepadConfig
from carctl.hw import gamepad as gp
from carctl.hw.gamepad import (
    EV_ABS,
    EV_KEY,
    EV_SYN,
    SYN_DROPPED,
    SYN_REPORT,
    FdSource,
    Gamepad,
    GamepadMapper,
    GamepadState,
    ScriptedSource,
    xbox_info,
)


def run(profile: str, events: list[gp.InputEvent], dead_zone: float = 0.1) -> GamepadState:
    info = xbox_info(profile)
    mapper = GamepadMapper(info, gp.choose_profile(info), dead_zone)
    for ev in events:
        mapper.handle(ev)
    return mapper.state(1.0)


# Full right, full up, left trigger fully, right trigger half, A held (recorded under xpadneo).
XPADNEO = [
    (EV_ABS, gp.ABS_X, 32767),
    (EV_ABS, gp.ABS_Y, -32768),
    (EV_ABS, gp.ABS_Z, 1023),
    (EV_ABS, gp.ABS_RZ, 512),
    (EV_ABS, gp.ABS_RX, -16384),
    (EV_KEY, 304, 1),
    (EV_ABS, gp.ABS_HAT0Y, -1),
    (EV_SYN, SYN_REPORT, 0),
]

# The same gestures under the stock Bluetooth driver (hid-generic/hid-microsoft).
STOCK_BT = [
    (EV_ABS, gp.ABS_X, 65535),
    (EV_ABS, gp.ABS_Y, 0),
    (EV_ABS, gp.ABS_BRAKE, 1023),
    (EV_ABS, gp.ABS_GAS, 512),
    (EV_ABS, gp.ABS_Z, 16384),
    (EV_KEY, 304, 1),
    (EV_ABS, gp.ABS_HAT0Y, -1),
    (EV_SYN, SYN_REPORT, 0),
]


@pytest.mark.parametrize(("profile", "events"), [("xpadneo", XPADNEO), ("xpad", XPADNEO)])
def test_xpad_family_mapping(profile: str, events: list[gp.InputEvent]) -> None:
    s = run(profile, events)
    assert s.profile == profile
    assert s.left_x == pytest.approx(1.0) and s.left_y == pytest.approx(1.0)
    assert s.left_trigger == pytest.approx(1.0)
    assert s.right_trigger == pytest.approx(0.5, abs=0.01)
    assert s.right_x == pytest.approx(-(0.5 - 0.1) / 0.9, abs=0.01)
    assert s.buttons == {"a"} and s.pressed("a")
    assert s.dpad_y == 1


def test_stock_bluetooth_mapping() -> None:
    s = run("bluetooth", STOCK_BT)
    assert s.profile == "bluetooth"
    assert s.left_x == pytest.approx(1.0) and s.left_y == pytest.approx(1.0)
    assert s.left_trigger == pytest.approx(1.0)
    assert s.right_trigger == pytest.approx(0.5, abs=0.01)
    assert s.right_x == pytest.approx(-(0.5 - 0.1) / 0.9, abs=0.01)
    assert s.pressed("a")


def test_profile_detection_and_override() -> None:
    assert gp.choose_profile(xbox_info("bluetooth")).name == "bluetooth"
    assert gp.choose_profile(xbox_info("xpadneo")).name == "xpadneo"
    assert gp.choose_profile(xbox_info("xpad")).name == "xpad"
    assert gp.choose_profile(xbox_info("xpad"), "bluetooth").name == "bluetooth"


def test_dead_zone_and_idle_centre() -> None:
    s = run("xpadneo", [(EV_ABS, gp.ABS_X, 2000), (EV_SYN, SYN_REPORT, 0)])
    assert s.left_x == 0.0 and s.left_y == 0.0 and s.left_trigger == 0.0
    s = run("bluetooth", [(EV_SYN, SYN_REPORT, 0)])
    assert s.right_x == 0.0 and s.right_y == 0.0


def test_syn_dropped_releases_buttons() -> None:
    info = xbox_info("xpadneo")
    mapper = GamepadMapper(info, gp.choose_profile(info), 0.1)

    def report(*events: gp.InputEvent) -> frozenset[str]:
        for ev in events:
            mapper.handle(ev)
        return mapper.state(1.0).buttons

    assert report((EV_KEY, 304, 1), (EV_SYN, SYN_REPORT, 0)) == {"a"}  # A held
    # The kernel lost events: A counts as released, and the rest of the broken packet
    # (B pressed) is dropped until the next report.
    assert report((EV_SYN, SYN_DROPPED, 0), (EV_KEY, 305, 1), (EV_SYN, SYN_REPORT, 0)) == set()
    assert report((EV_KEY, 305, 1), (EV_SYN, SYN_REPORT, 0)) == {"b"}  # in sync again


def test_matching_by_capabilities_name_and_uniq() -> None:
    pad = xbox_info("xpadneo")
    keyboard = gp.DeviceInfo("AT keyboard", {}, frozenset({30, 31}))
    assert gp.matches(pad, GamepadConfig())
    assert not gp.matches(keyboard, GamepadConfig())
    assert gp.matches(pad, GamepadConfig(name="xbox wireless"))
    assert not gp.matches(pad, GamepadConfig(name="8BitDo"))
    assert not gp.matches(pad, GamepadConfig(uniq="11:22:33:44:55:66"))


async def wait_for(pad: Gamepad, pred: object, within: float = 1.0) -> GamepadState:
    async with asyncio.timeout(within):
        while True:
            s = pad.latest
            if s is not None and callable(pred) and pred(s):
                return s
            await pad.state.next()


@pytest.mark.realtime
async def test_disconnect_is_published_at_once_and_pad_rediscovered() -> None:
    devices: list[ScriptedSource] = []
    config = GamepadConfig(rescan_interval=0.02)
    pad = Gamepad(config, MonotonicClock(), discover=lambda: list(devices))
    await pad.start()
    try:
        assert not pad.connected
        src = ScriptedSource(xbox_info("xpadneo"))
        devices.append(src)
        await wait_for(pad, lambda s: s.connected)
        src.push((EV_KEY, 304, 1))
        held = await wait_for(pad, lambda s: s.pressed("a"))
        devices.clear()
        src.disconnect()
        gone = await wait_for(pad, lambda s: not s.connected, 0.1)
        assert gone.stamp >= held.stamp and not gone.pressed("a")
        again = ScriptedSource(xbox_info("bluetooth"))
        devices.append(again)
        back = await wait_for(pad, lambda s: s.connected)
        assert back.profile == "bluetooth" and back.buttons == frozenset()
    finally:
        await pad.stop()


async def test_fd_source_reads_input_event_records_from_a_pipe() -> None:
    r, w = os.pipe()
    src = FdSource(r, xbox_info("xpad"))
    fmt = struct.Struct("llHHi")
    records = [(1, 2, EV_KEY, 304, 1), (1, 3, EV_ABS, gp.ABS_X, -32768), (1, 4, EV_SYN, 0, 0)]
    blob = b"".join(fmt.pack(*rec) for rec in records)
    os.write(w, blob[:30])  # a record and the start of the next: split across reads
    assert await asyncio.wait_for(src.read(), 1.0) == [(EV_KEY, 304, 1)]
    waiting = asyncio.ensure_future(src.read())  # nothing readable: it waits for the fd
    os.write(w, blob[30:])
    rest = await asyncio.wait_for(waiting, 1.0)
    assert rest == [(EV_ABS, gp.ABS_X, -32768), (EV_SYN, 0, 0)]
    os.close(w)
    with pytest.raises(OSError):
        await asyncio.wait_for(src.read(), 1.0)
    src.close()
