"""HUD figures: telemetry rate reaching N websocket clients, and what serving them costs
the event loop (the tick jitter of a 100 Hz loop sharing it, like the control loop).

Runs the real app on 127.0.0.1 with the tests' fake runtime publishing telemetry at 50 Hz
and scans at 25 Hz; the clients run in a child process (as browsers would elsewhere), so the
tick figures are the server's cost. The same loop is first timed with no HUD at all: on a
shared machine that baseline says how much of the lateness is other load.
``.venv/bin/python bench/hud_rate.py [--clients 5] [--seconds 5]``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import tempfile
from pathlib import Path

import aiohttp

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tests.hud_fixtures import TOKEN, publish_forever, running_hud  # noqa: E402


async def _client(url: str, seconds: float, token: str) -> tuple[int, int]:
    telemetry = scans = 0
    async with aiohttp.ClientSession() as session, session.ws_connect(url) as ws:
        await ws.send_json({"type": "auth", "token": token})  # nothing flows before it
        loop = asyncio.get_running_loop()
        end = loop.time() + seconds
        while (left := end - loop.time()) > 0:
            try:
                msg = await ws.receive(timeout=left)
            except TimeoutError:
                break
            kind = json.loads(msg.data)["type"]
            telemetry += kind == "telemetry"
            scans += kind == "scan"
    return telemetry, scans


async def _ticks(seconds: float) -> list[float]:
    """Lateness (ms) of a 100 Hz loop on the same event loop as the server."""
    loop = asyncio.get_running_loop()
    late: list[float] = []
    due = loop.time()
    end = due + seconds
    while due < end:
        due += 0.01
        await asyncio.sleep(max(0.0, due - loop.time()))
        late.append((loop.time() - due) * 1000.0)
    return late


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return round(ordered[min(len(ordered) - 1, int(len(ordered) * q))], 2)


async def _clients_only(url: str, clients: int, seconds: float, token: str) -> None:
    results = await asyncio.gather(*(_client(url, seconds, token) for _ in range(clients)))
    print(json.dumps(results))


async def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--clients", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--clients-only", metavar="URL", help=argparse.SUPPRESS)
    ap.add_argument("--token", default=TOKEN, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.clients_only:
        await _clients_only(args.clients_only, args.clients, args.seconds, args.token)
        return
    idle = await _ticks(args.seconds)
    with tempfile.TemporaryDirectory() as tmp:
        async with running_hud(Path(tmp)) as hud:
            publisher = asyncio.create_task(publish_forever(hud.hub, hz=50.0))
            url = str(hud.client.make_url("/ws"))
            child = await asyncio.create_subprocess_exec(
                sys.executable,
                __file__,
                "--clients-only",
                url,
                "--clients",
                str(args.clients),
                "--seconds",
                str(args.seconds),
                stdout=asyncio.subprocess.PIPE,
            )
            await asyncio.sleep(0.5)  # let the clients connect before timing
            late = await _ticks(args.seconds - 1.0)
            out, _ = await child.communicate()
            publisher.cancel()
    results = json.loads(out)
    rates = [t / args.seconds for t, _ in results]
    scan_rates = [s / args.seconds for _, s in results]
    report = {
        "clients": args.clients,
        "telemetry_hz_min": round(min(rates), 1),
        "telemetry_hz_mean": round(statistics.mean(rates), 1),
        "scan_hz_min": round(min(scan_rates), 1),
        "tick_late_ms_p50": _pct(late, 0.5),
        "tick_late_ms_p99": _pct(late, 0.99),
        "idle_tick_late_ms_p50": _pct(idle, 0.5),
        "idle_tick_late_ms_p99": _pct(idle, 0.99),
    }
    print(json.dumps(report))


if __name__ == "__main__":
    asyncio.run(main())
