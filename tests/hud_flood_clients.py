"""Clients that flood a HUD the way a stranger on the Wi-Fi (or a runaway tab) would.

Run in a process of their own (``python -m tests.hud_flood_clients KIND …``), so the flood's
own work never lands on the event loop being measured. Each prints ``flooding`` once it
has started and one JSON line of what it did when ``--seconds`` are over.

Kinds: ``ws-ping`` (websocket ping messages as fast as the socket takes them, reconnecting
when closed), ``get`` (one path as fast as possible), ``reports`` (bursts of ``--count``
report requests at once), ``idle`` (``--count`` connections that never send), and
``slow-header`` (``--count`` connections sending one header byte every ``--interval``).
Both of the last two reconnect whenever the server closes them. ``ticker`` floods nothing:
it keeps a bare 100 Hz schedule until ``--seconds`` or SIGTERM and prints its wake-up
times (CLOCK_MONOTONIC) — what the machine alone costs a process, as a reference.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import sys
import time
from collections import Counter
from typing import Any
from urllib.parse import urlsplit

import aiohttp

SLOW_HEADER = b"GET / HTTP/1.1\r\nHost: car\r\nUser-Agent: " + b"s" * 4000


async def ws_ping(base: str, seconds: float, token: str | None, out: Counter[str]) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + seconds
    async with aiohttp.ClientSession() as http:
        while loop.time() < end:
            try:
                async with http.ws_connect(base + "/ws", headers={"Origin": base}) as ws:
                    out["connections"] += 1
                    if token:
                        await ws.send_json({"type": "auth", "token": token})
                    while loop.time() < end and not ws.closed:
                        await ws.send_str('{"type":"ping"}')
                        out["sent"] += 1
                out["closed"] += 1
            except (aiohttp.ClientError, ConnectionError, RuntimeError) as exc:
                out[f"error {type(exc).__name__}"] += 1
                await asyncio.sleep(0.001)


async def get_loop(
    base: str, path: str, seconds: float, token: str | None, out: Counter[str]
) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + seconds
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    async with aiohttp.ClientSession() as http:
        while loop.time() < end:
            try:
                async with http.get(base + path, headers=headers) as r:
                    await r.read()
                    out[str(r.status)] += 1
            except (aiohttp.ClientError, ConnectionError) as exc:
                out[f"error {type(exc).__name__}"] += 1
                await asyncio.sleep(0.001)


async def reports(
    base: str, path: str, seconds: float, token: str | None, count: int, out: Counter[str]
) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + seconds
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    timeout = aiohttp.ClientTimeout(total=60.0)
    async with aiohttp.ClientSession(timeout=timeout) as http:

        async def one() -> None:
            try:
                async with http.get(base + path, headers=headers) as r:
                    body = await r.read()
                    out[str(r.status)] += 1
                    if r.status == 200:
                        out["bytes"] += len(body)
            except (aiohttp.ClientError, ConnectionError, TimeoutError) as exc:
                out[f"error {type(exc).__name__}"] += 1

        while loop.time() < end:
            await asyncio.gather(*(one() for _ in range(count)))
            out["bursts"] += 1


async def _hold_open(
    host: str, port: int, end: float, slow: float | None, out: Counter[str]
) -> None:
    """One connection kept open (and re-opened when closed) until ``end``."""
    loop = asyncio.get_running_loop()
    while loop.time() < end:
        try:
            reader, writer = await asyncio.open_connection(host, port)
        except OSError:
            out["refused"] += 1
            await asyncio.sleep(0.1)
            continue
        out["connections"] += 1
        opened = loop.time()
        try:
            sent = 0
            while loop.time() < end:
                if slow is None:
                    data = await asyncio.wait_for(reader.read(1024), end - loop.time())
                else:
                    writer.write(SLOW_HEADER[sent % len(SLOW_HEADER) : sent % len(SLOW_HEADER) + 1])
                    sent += 1
                    await writer.drain()
                    try:
                        data = await asyncio.wait_for(reader.read(1024), slow)
                    except TimeoutError:
                        continue
                if not data:
                    out["closed by server"] += 1
                    out["held_ms"] += int((loop.time() - opened) * 1000)
                    break
                out["answers"] += 1
        except (TimeoutError, ConnectionError):
            pass
        finally:
            writer.close()


async def hold_many(
    base: str, seconds: float, count: int, slow: float | None, out: Counter[str]
) -> None:
    parts = urlsplit(base)
    host, port = parts.hostname or "127.0.0.1", parts.port or 80
    end = asyncio.get_running_loop().time() + seconds
    await asyncio.gather(*(_hold_open(host, port, end, slow, out) for _ in range(count)))


async def ticker(seconds: float) -> list[float]:
    """Wake-up times of a bare 100 Hz schedule, until ``seconds`` or SIGTERM."""
    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    times: list[float] = []
    due = time.monotonic()
    end = due + seconds
    while due < end and not stop.is_set():
        due += 0.01
        await asyncio.sleep(max(0.0, due - time.monotonic()))
        times.append(time.monotonic())
    return times


async def run(args: argparse.Namespace) -> dict[str, Any]:
    out: Counter[str] = Counter()
    print("flooding", flush=True)
    if args.kind == "ticker":
        return {"times": await ticker(args.seconds)}
    if args.kind == "ws-ping":
        await ws_ping(args.base, args.seconds, args.token, out)
    elif args.kind == "get":
        await get_loop(args.base, args.path, args.seconds, args.token, out)
    elif args.kind == "reports":
        await reports(args.base, args.path, args.seconds, args.token, args.count, out)
    elif args.kind == "idle":
        await hold_many(args.base, args.seconds, args.count, None, out)
    else:
        await hold_many(args.base, args.seconds, args.count, args.interval, out)
    return dict(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument(
        "kind", choices=["ws-ping", "get", "reports", "idle", "slow-header", "ticker"]
    )
    parser.add_argument("base", help="http://host:port")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--path", default="/api/params/schema")
    parser.add_argument("--token", default=None)
    parser.add_argument("--count", type=int, default=20)
    parser.add_argument("--interval", type=float, default=0.5)
    args = parser.parse_args(argv)
    result = asyncio.run(run(args))
    print(json.dumps({"kind": args.kind, **result}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
