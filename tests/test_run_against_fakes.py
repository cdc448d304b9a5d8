"""`carctl run` as on the car, against `carctl sim --devices-only` in another process: the
same executables, the real protocols, only loopback and a pty between them."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any
from urllib.parse import unquote

import aiohttp
import pytest

from tests.notify_server import NotifyServer

pytestmark = pytest.mark.realtime


def _read_until(proc: subprocess.Popen[str], prefix: str, timeout: float = 20.0) -> str:
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if line.startswith(prefix):
            return line.removeprefix(prefix).strip()
    raise AssertionError(f"no line starting with {prefix!r}")


def _stop(*procs: subprocess.Popen[str] | None) -> None:
    """SIGTERM what still runs (the way systemd stops it), SIGKILL after 10 s."""
    for proc in procs:
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()


def test_carctl_run_connects_to_the_simulated_car_holds_it_and_stops_cleanly(
    tmp_path: Path,
) -> None:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    sim = subprocess.Popen(
        [sys.executable, "-m", "carctl", "sim", "--devices-only"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env,
    )  # fmt: skip
    run: subprocess.Popen[str] | None = None
    try:
        lidar = _read_until(sim, "LiDAR: tcp://")
        vesc = _read_until(sim, "VESC: ")
        host, port = lidar.rsplit(":", 1)
        assert host == "127.0.0.1"
        config = tmp_path / "car.toml"
        config.write_text(
            f'[lidar]\nhost = "127.0.0.1"\nport = {port}\n[vesc]\nport = "{vesc}"\n'
            f'[web]\nport = 0\n[paths]\ndata_dir = "{tmp_path / "data"}"\n'
        )
        csv = tmp_path / "run.csv"
        run = subprocess.Popen(
            [sys.executable, "-m", "carctl", "run", "--config", str(config),
             "--telemetry", str(csv)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        )  # fmt: skip
        hud = _read_until(run, "HUD: ")
        assert hud.startswith("http://127.0.0.1:")
        # Connected, streaming, polling; nobody holds a dead-man: 40 rows of the HUD's
        # telemetry (2 s at its 20 Hz), at least one of them ready to drive.
        base, _, fragment = hud.partition("/#token=")
        rows_seen = asyncio.run(_telemetry(base, unquote(fragment), 40))
        assert any(r["Safety"].startswith("ready") for r in rows_seen)
        run.send_signal(signal.SIGTERM)
        assert run.wait(timeout=10) == 0
        lines = csv.read_text().splitlines()
        header = lines[0].split(";")
        rows = [dict(zip(header, line.split(";"), strict=True)) for line in lines[1:]]
        assert len(rows) > 20
        assert {r["DriveMode"] for r in rows} == {"LOCKED"}  # no dead-man: never moved
        assert any(r["Safety"].startswith("ready") for r in rows), {r["Safety"] for r in rows}
        volts = [float(r["VIn"]) for r in rows if r["VIn"]]
        assert volts and min(volts) > 10.0  # the fake VESC's battery, read over the pty
    finally:
        _stop(run, sim)
    assert sim.returncode == 0


async def _telemetry(hud: str, token: str, n: int) -> list[dict[str, Any]]:
    """The next ``n`` telemetry rows the HUD streams (after the token: it sends nothing
    before)."""
    rows: list[dict[str, Any]] = []
    async with (
        asyncio.timeout(30.0),
        aiohttp.ClientSession() as http,
        http.ws_connect(hud + "/ws", headers={"Origin": hud}) as ws,
    ):
        await ws.send_json({"type": "auth", "token": token})
        async for msg in ws:
            data = msg.json()
            if data.get("type") == "telemetry":
                rows.append(data["row"])
                if len(rows) >= n:
                    break
    return rows


async def _ready_then_hold_to_drive(hud: str, token: str, server: NotifyServer) -> list[str]:
    """Wait for READY and pings, then drive by the HUD's hold-to-drive as an operator
    would: hold, watch the HUD's own telemetry, and if a fault latched (a loaded machine
    can age a scan past 100 ms) let go and press again. Returns the modes seen."""
    await server.until(lambda: server.first("READY") is not None)
    ready = server.first("READY")
    assert ready is not None and "LiDAR ok, VESC ok" in ready["STATUS"]
    await server.until(lambda: server.count("WATCHDOG") >= 2)
    seen: list[str] = []
    async with (
        aiohttp.ClientSession() as http,
        http.ws_connect(hud + "/ws", headers={"Origin": hud}) as ws,
    ):
        row = asyncio.Event()

        async def watch() -> None:
            async for msg in ws:
                data = msg.json()
                if data.get("type") == "telemetry":
                    seen.append(str(data["row"].get("DriveMode")))
                    row.set()

        async def rows(k: int) -> None:
            target = len(seen) + k
            async with asyncio.timeout(5.0):
                while len(seen) < target:
                    row.clear()
                    await row.wait()

        watcher = asyncio.create_task(watch())
        try:
            for _ in range(3):  # presses
                driven = 0
                for _ in range(40):  # hold for up to 2 s
                    await ws.send_json({"type": "deadman", "token": token, "held": True})
                    await asyncio.sleep(0.05)
                    driven = driven + 1 if seen and seen[-1] == "AUTONOMOUS" else driven
                    if driven >= 20:  # a second of driving
                        break
                await ws.send_json({"type": "deadman", "token": token, "held": False})
                if driven >= 20:
                    break
                await rows(6)  # let go before pressing again: 6 rows at 20 Hz (0.3 s)
        finally:
            watcher.cancel()
    return seen


def test_carctl_run_under_systemd_is_ready_drives_on_a_held_deadman_and_stops(
    tmp_path: Path,
) -> None:
    """As systemd runs it: ``$NOTIFY_SOCKET`` (abstract) and ``$WATCHDOG_USEC`` set; the
    HUD's hold-to-drive is the dead-man (no gamepad here)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    sim = subprocess.Popen(
        [sys.executable, "-m", "carctl", "sim", "--devices-only"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env,
    )  # fmt: skip
    server = NotifyServer.abstract()
    run: subprocess.Popen[str] | None = None
    try:
        port = _read_until(sim, "LiDAR: tcp://").rsplit(":", 1)[1]
        vesc = _read_until(sim, "VESC: ")
        config = tmp_path / "car.toml"
        token = "track-day-token"
        config.write_text(
            f'[lidar]\nhost = "127.0.0.1"\nport = {port}\n[vesc]\nport = "{vesc}"\n'
            f'[web]\nport = 0\ntoken = "{token}"\n[paths]\ndata_dir = "{tmp_path / "data"}"\n'
        )
        csv = tmp_path / "run.csv"
        service_env = {**env, "NOTIFY_SOCKET": server.address, "WATCHDOG_USEC": "1000000"}
        run = subprocess.Popen(
            [sys.executable, "-m", "carctl", "run", "--config", str(config),
             "--telemetry", str(csv)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=service_env,
        )  # fmt: skip
        hud = _read_until(run, "HUD: ").split("#")[0].rstrip("/")
        modes = asyncio.run(_ready_then_hold_to_drive(hud, token, server))
        assert "AUTONOMOUS" in modes, sorted(set(modes))

        run.send_signal(signal.SIGTERM)
        assert run.wait(timeout=10) == 0
        server.drain()
        assert server.snapshot()[-1].get("STOPPING") == "1"
        lines = csv.read_text().splitlines()
        header = lines[0].split(";")
        rows = [dict(zip(header, line.split(";"), strict=True)) for line in lines[1:]]
        driving = [r for r in rows if r["DriveMode"] == "AUTONOMOUS"]
        why = sorted({(r["DriveMode"], r["Safety"]) for r in rows})
        assert driving and max(float(r["Speed"]) for r in driving) > 0.5, why
        assert rows[-1]["DriveMode"] == "LOCKED"  # braked on the way out
        # systemctl status told the mode as it changed.
        statuses = [m["STATUS"] for m in server.snapshot() if "STATUS" in m]
        assert any(s.startswith("AUTONOMOUS") for s in statuses), statuses
        assert run.stderr is not None
        log = run.stderr.read()
        assert 'level=info logger=carctl.daemon.monitor msg="ready after' in log, log
    finally:
        server.close()
        _stop(run, sim)
