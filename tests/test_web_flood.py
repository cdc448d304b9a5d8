"""End to end: the runtime drives the simulated car behind its fakes, serves its HUD, and
strangers flood that HUD from other processes (no token: websocket pings, schema GETs).
The control tick keeps its period — counted in ticks and VESC commands against the same
run's quiet stretch — and the operator's hold-to-drive still drives and still brakes.

The machine is shared (2 cores, other test runs beside). What is tested is the HUD's use of
the car's loop, not the flood clients' use of the CPU, so the floods run at ``nice`` +10
(on the car they come from other machines over Wi-Fi; ``bench/hud_flood.py`` measures
them at equal priority). A bare 100 Hz ticker in a process of its own runs throughout as
the reference: the runtime may lose no more ticks than that reference lost in the same
windows, plus a margin (:data:`MARGIN`: this process also runs the simulated car and needs
far more CPU than the reference, which a saturated machine takes its share of). The
unguarded HUD lost ~90 % of the ticks; the precise figures are the bench's
(docs/benchmarks.md)."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import aiohttp
import numpy as np

from carctl.messages import MotorCommand
from carctl.runtime.control import CONTROL_DT
from carctl.web.service import start_hud
from tests.safety_rig import Rig

ROOT = Path(__file__).resolve().parent.parent
TOKEN = "flood-test-token-0123456789"
FLOOD_S = 4.0
PRESSES = 3
MARGIN = 0.25  # of the quiet tick rate
QUIET_TICKS = 150


def _flood(kind: str, base: str, *extra: str, nice: int = 10) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "tests.hud_flood_clients", kind, base, "--seconds", str(FLOOD_S),
         *extra],
        cwd=ROOT, stdout=subprocess.PIPE, text=True, preexec_fn=lambda: os.nice(nice),
    )  # fmt: skip


async def _ticks_until(rig: Rig, ticks: int) -> None:
    async with asyncio.timeout(30.0):
        while rig.rt.ticks < ticks:  # noqa: ASYNC110 - counted ticks are what we wait on
            await asyncio.sleep(CONTROL_DT)


def _drove(sent: list[tuple[float, bool]], since: float) -> bool:
    """Half a second of driving commands since ``since``."""
    return sum(not braking for t, braking in sent if t >= since) >= 50


def _rate(times: np.ndarray, start: float, end: float) -> float:
    return float(((times >= start) & (times <= end)).sum()) / (end - start)


async def test_a_flood_without_token_leaves_the_control_tick_its_period(tmp_path: Path) -> None:
    rig = Rig(tmp_path, pad=False)
    reference = _flood("ticker", "-", "--seconds", "120", nice=0)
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
        released_at: list[float] = []  # when the let-go reached the car
        release = rt.release_deadman

        def timed_release(client: str) -> None:
            released_at.append(time.monotonic())
            release(client)

        rt.release_deadman = timed_release  # type: ignore[method-assign]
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

                assert reference.stdout is not None  # the reference ticks from now on
                assert await asyncio.to_thread(reference.stdout.readline) == "flooding\n"
                start, q0 = rt.ticks, time.monotonic()
                await _ticks_until(rig, start + QUIET_TICKS)
                q1 = time.monotonic()
                quiet_rate = QUIET_TICKS / (q1 - q0)

                floods = [_flood("ws-ping", base) for _ in range(2)]
                floods += [_flood("get", base, "--path", "/api/params/schema") for _ in range(2)]
                for proc in floods:
                    assert proc.stdout is not None
                    assert await asyncio.to_thread(proc.stdout.readline) == "flooding\n"
                ticks0, f0 = rt.ticks, time.monotonic()
                # Mid-flood the operator holds to drive until the car has driven for half a
                # second, then lets go. A loaded machine can age a scan past its limit and
                # latch a fault; the operator then lets go and presses again, as on the car.
                for _ in range(PRESSES):
                    pressed = time.monotonic()
                    while time.monotonic() - pressed < 1.0 and not _drove(sent, pressed):
                        await ws.send_json({"type": "deadman", "held": True})
                        await asyncio.sleep(0.05)
                    await ws.send_json({"type": "deadman", "held": False})
                    if _drove(sent, pressed):
                        break
                    await asyncio.sleep(0.2)
                outputs = [await asyncio.to_thread(p.communicate, timeout=60) for p in floods]
                ticks1, f1 = rt.ticks, time.monotonic()
                watcher.cancel()
        finally:
            await hud.close()
            reference.send_signal(signal.SIGTERM)
            out, _ = await asyncio.to_thread(reference.communicate, timeout=30)
    ref = np.asarray(json.loads(out.strip().splitlines()[-1])["times"])
    ref_kept = _rate(ref, f0, f1) / _rate(ref, q0, q1)  # what the machine left any process
    flood_rate = (ticks1 - ticks0) / (f1 - f0)
    kept = min(1.0, ref_kept)
    assert flood_rate / quiet_rate >= kept - MARGIN, (flood_rate, quiet_rate, ref_kept)
    times = np.array([t for t, _ in sent if f0 <= t <= f1])
    ref_gaps = np.diff(ref[(ref >= f0) & (ref <= f1)])
    p99 = np.percentile(np.diff(times), 99)
    assert p99 < np.percentile(ref_gaps, 99) + 0.1, p99  # the unguarded HUD's: ~0.4 s
    tel = np.asarray(telemetry)  # 25 Hz sent; the operator's view stays live as when quiet
    assert _rate(tel, f0, f1) >= (kept - MARGIN) * _rate(tel, q0, q1), _rate(tel, f0, f1)
    # Hold-to-drive drove, and letting go braked at the next tick once it reached the car.
    released = released_at[-1]
    assert _drove(sent, pressed) and f0 <= pressed <= f1
    after = [braking for t, braking in sent if t >= released]
    assert after[0] is True, after[:5]
    # The flood did reach the HUD, and was turned away.
    results = [json.loads(out.strip().splitlines()[-1]) for out, _ in outputs]
    assert sum(r.get("sent", 0) for r in results if r["kind"] == "ws-ping") > 100
    c = hud.hub.counters
    assert c.auth_refused > 0 and c.http_unauthorized > 0
    assert c.frames_sent < 2 * len(telemetry)  # nothing streamed to the strangers
