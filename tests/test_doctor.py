"""``carctl doctor`` against the fakes, and against nothing at all."""

from __future__ import annotations

import io
import socket

import numpy as np
import pytest

from carctl.clock import MonotonicClock
from carctl.config import Config, GamepadConfig, LidarConfig, VescConfig
from carctl.hw.doctor import run_doctor
from carctl.hw.gamepad import EV_KEY, ScriptedSource, xbox_info
from carctl.sim.fake_hokuyo import FakeHokuyo
from carctl.sim.fake_vesc import FakeVesc, SimplePlant


@pytest.mark.realtime
async def test_all_devices_answer() -> None:
    clock = MonotonicClock()
    lidar = FakeHokuyo(lambda: np.full(1081, 4.0), clock)
    vesc = FakeVesc(SimplePlant(clock), clock)
    await lidar.start()
    await vesc.start()
    pad = ScriptedSource(xbox_info("xpadneo"))
    pad.push((EV_KEY, 304, 1))
    config = Config(
        lidar=LidarConfig(host="127.0.0.1", port=lidar.port),
        vesc=VescConfig(port=vesc.port),
        gamepad=GamepadConfig(name="Xbox"),
    )
    out = io.StringIO()
    try:
        code = await run_doctor(config, out, gamepad_discover=lambda: [pad], window=0.3)
    finally:
        await lidar.stop()
        await vesc.stop()
    text = out.getvalue()
    assert code == 0, text
    lines = {line.split()[0]: line for line in text.splitlines()}
    assert "OK" in lines["LiDAR"] and "1081 steps over 270°" in lines["LiDAR"]
    rate = float(lines["LiDAR"].split(" Hz")[0].split()[-1])
    assert 30.0 < rate < 50.0
    assert "OK" in lines["VESC"] and "firmware 5.03 FOCBOX" in lines["VESC"]
    assert "fault none" in lines["VESC"] and "v_in 12.6 V" in lines["VESC"]
    assert "profile xpadneo" in lines["Gamepad"] and "buttons held: a" in lines["Gamepad"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def test_nothing_connected_says_what_to_fix(tmp_path: object) -> None:
    config = Config(
        lidar=LidarConfig(host="127.0.0.1", port=free_port()),
        vesc=VescConfig(port="/nonexistent/ttyACM9"),
    )
    out = io.StringIO()
    code = await run_doctor(config, out, gamepad_discover=list, window=0.1)
    text = out.getvalue()
    assert code == 1
    assert "LiDAR    FAIL" in text and "ConnectionRefused" in text
    assert "VESC     FAIL" in text and "/dev/ttyACM*" in text
    assert "Gamepad  FAIL" in text and "bluetoothctl" in text
    assert text.count("fix:") == 3


@pytest.mark.realtime
async def test_vesc_fault_is_a_failure() -> None:
    clock = MonotonicClock()
    vesc = FakeVesc(SimplePlant(clock), clock)
    vesc.fault = 2
    await vesc.start()
    config = Config(
        lidar=LidarConfig(host="127.0.0.1", port=free_port()), vesc=VescConfig(port=vesc.port)
    )
    out = io.StringIO()
    try:
        code = await run_doctor(config, out, gamepad_discover=list, window=0.1)
    finally:
        await vesc.stop()
    assert code == 1
    assert "fault under voltage" in out.getvalue()
