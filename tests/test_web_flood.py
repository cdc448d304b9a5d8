"""End to end: the runtime drives the simulated car behind its fakes, serves its HUD, and
strangers flood that HUD from other processes (no token: websocket pings, schema GETs).
The control tick keeps its period — counted in ticks and VESC commands against the same
run's quiet stretch — and the operator's hold-to-drive still drives and still brakes."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
from pathlib import Path

import aiohttp
import numpy as np

from carctl.control import CONTROL_DT
from carctl.messages import MotorCommand
from carctl.web.service import start_hud
from tests.safety_rig import Rig

ROOT = Path(__file__).resolve().parent.parent
TOKEN = "flood-test-token-0123456789"
FLOOD_S = 3.0
QUIET_TICKS = 150


def _flood(kind: str, base: str, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "tests.hud_flood_clients", kind, base, "--seconds", str(FLOOD_S),
         *extra],
        cwd=ROOT, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip


async def _ticks_until(rig: Rig, ticks: int) -> None:
    async with asyncio.timeout(30.0):
        while rig.rt.ticks < ticks:  # noqa: ASYNC110 - counted ticks are what we wait on
            await asyncio.sleep(CONTROL_DT)


async def test_a_flood_without_token_leaves_the_control_tick_its_period(tmp_path: Path) -> None:
    rig = Rig(tmp_path, pad=False)
    async with rig:
        rt = rig.rt
        base_cfg = rig.runtime_config()
        config = base_cfg.model_copy(
            update={
                "web": base_cfg.web.model_copy(update={"port": 0, "token": TOKEN}),
                "paths": base_cfg.paths.model_copy(update={"data_dir": str(tmp_path / "data")}),
            }
        )
        sent: list[tuple[float, bool]] = []  # each motor command: monotonic time, braking
        send = rt.vesc.send

        def timed(cmd: MotorCommand) -> bool:
            sent.append((time.monotonic(), cmd.brake_current is not None))
            return send(cmd)

        rt.vesc.send = timed  # type: ignore[method-assign,assignment]
        hud = await start_hud(config, rt.store, rt, rig.clock)
        base = f"http://127.0.0.1:{hud.port}"
        telemetry: list[float] = []
        try:
            async with (
                aiohttp.ClientSession() as http,
                http.ws_connect(base + "/ws", headers={"Origin": base}) as ws,
            ):
                await ws.send_json({"type": "auth", "token": TOKEN})

                async def watch() -> None:
                    async for msg in ws:
                        if json.loads(msg.data)["type"] == "telemetry":
                            telemetry.append(time.monotonic())

                watcher = asyncio.create_task(watch())
                await rig.until(lambda: rt.status.reason.startswith("ready"), within=15.0)

                start, t0 = rt.ticks, time.monotonic()
                await _ticks_until(rig, start + QUIET_TICKS)
                quiet_rate = QUIET_TICKS / (time.monotonic() - t0)

                floods = [_flood("ws-ping", base) for _ in range(2)]
                floods += [_flood("get", base, "--path", "/api/params/schema") for _ in range(2)]
                for proc in floods:
                    assert proc.stdout is not None
                    assert await asyncio.to_thread(proc.stdout.readline) == "flooding\n"
                ticks0, f0 = rt.ticks, time.monotonic()
                # The operator holds to drive for a second, then lets go, mid-flood.
                pressed = time.monotonic()
                while time.monotonic() - pressed < 1.0:
                    await ws.send_json({"type": "deadman", "held": True})
                    await asyncio.sleep(0.05)
                await ws.send_json({"type": "deadman", "held": False})
                released = time.monotonic()
                outputs = [await asyncio.to_thread(p.communicate, timeout=60) for p in floods]
                ticks1, f1 = rt.ticks, time.monotonic()
                watcher.cancel()
        finally:
            await hud.close()

    flood_rate = (ticks1 - ticks0) / (f1 - f0)
    assert flood_rate >= 0.85 * quiet_rate, (flood_rate, quiet_rate)
    times = np.array([t for t, _ in sent if f0 <= t <= f1])
    assert len(times) >= 0.85 * (f1 - f0) / CONTROL_DT
    assert np.percentile(np.diff(times), 99) < 0.05  # the unguarded HUD: ~0.4 s
    assert sum(f0 <= t <= f1 for t in telemetry) / (f1 - f0) >= 20.0
    # Hold-to-drive drove, and letting go braked at the next tick.
    assert any(not braking for t, braking in sent if pressed + 0.3 <= t <= released)
    after = [braking for t, braking in sent if t >= released]
    assert after.index(True) <= 1, after[:5]
    # The flood did reach the HUD, and was turned away.
    results = [json.loads(out.strip().splitlines()[-1]) for out, _ in outputs]
    assert sum(r.get("sent", 0) for r in results if r["kind"] == "ws-ping") > 100
    c = hud.hub.counters
    assert c.auth_refused > 0 and c.http_unauthorized > 0
    assert c.frames_sent < 2 * len(telemetry)  # nothing streamed to the strangers
