"""The HUD on the real-time simulator, before `carctl sim` serves it itself.

Runs the simulated car and carctl's runtime through the real drivers (``run_protocol``)
without autodrive, so the car drives only while someone holds the HUD's hold-to-drive, and
serves the HUD on 127.0.0.1:8080 (``--port``). This is also the reference for wiring the
HUD into ``carctl sim``: the same calls, in the same order.
``.venv/bin/python bench/hud_sim.py [--port 8080] [--seconds 0 = until Ctrl-C]``
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import tempfile
from pathlib import Path

from aiohttp import web

from carctl.clock import MonotonicClock
from carctl.config import Config
from carctl.params import ParamStore
from carctl.runtime import Runtime
from carctl.sim.devices import SimulatedCar
from carctl.sim.protocol import run_protocol
from carctl.sim.runner import Referee
from carctl.sim.telemetry import with_sim_truth
from carctl.sim.track import load_track
from carctl.sim.world import World
from carctl.telemetry.stats import TelemetryStats
from carctl.web import HudHub, create_app, generate_token, hud_url, start_site
from carctl.web.feed import feed

# 25 Hz: the HUD's own rows (its own statistics), a margin over the 20 Hz goal; the CSV
# keeps the seed's [telemetry] interval of 50 ms.
HUD_INTERVAL = 0.04


async def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--port", type=int, default=8080)
    ap.add_argument("--seconds", type=float, default=0.0)
    ap.add_argument("--token", default="")
    args = ap.parse_args()
    config = Config()
    store = ParamStore()
    clock = MonotonicClock()
    track = load_track("seed")
    world = World(track, config, [], seed=0)
    referee = Referee(world, 1000, track_name=track.name, driver_name="wf5")
    token = args.token or generate_token()
    hub = HudHub()
    stop = asyncio.Event()
    started: list[tuple[web.AppRunner, asyncio.Task[None]]] = []
    pending: set[asyncio.Task[None]] = set()  # keeps the start-up task referenced

    def on_ready(car: SimulatedCar, runtime: Runtime | None) -> None:
        assert runtime is not None
        app = create_app(
            hub,
            store=store,
            token=token,
            presets_dir=Path(tempfile.gettempdir()) / "carctl-presets",
            on_heartbeat=runtime.heartbeat.beat,
            on_release=runtime.heartbeat.release,
            clock=clock.now,  # the clock the supervisor judges heartbeats by
        )

        async def serve() -> None:
            try:
                runner = await start_site(app, "127.0.0.1", args.port)
            except OSError as exc:
                print(f"HUD: cannot listen on 127.0.0.1:{args.port}: {exc}", file=sys.stderr)
                stop.set()
                return
            task = feed(
                hub,
                runtime,
                TelemetryStats.for_config(config),
                HUD_INTERVAL,
                lambda: with_sim_truth(runtime.telemetry_frame(), world),
            )
            started.append((runner, asyncio.create_task(task, name="hud feed")))
            print(f"HUD: {hud_url('127.0.0.1', args.port, token)}", flush=True)

        pending.add(asyncio.get_running_loop().create_task(serve()))
        if args.seconds > 0:
            asyncio.get_running_loop().call_later(args.seconds, stop.set)

    try:
        await run_protocol(
            world,
            config,
            store,
            referee,
            autodrive=False,
            until_done=False,
            status=True,
            clock=clock,
            on_ready=on_ready,
            stop=stop,
        )
    finally:
        for runner, task in started:
            task.cancel()
            await runner.cleanup()  # closes the websockets: any held dead-man is let go
    return 0


if __name__ == "__main__":
    sys.exit(asyncio.run(main()))
