"""The HUD as one service of the car's process: app, site and feed started together and
stopped together, from the ``[web]`` configuration."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass

from aiohttp import web

from carctl.clock import Clock
from carctl.config import Config
from carctl.params import ParamStore
from carctl.tasks import cancel_and_wait
from carctl.telemetry import TelemetryFrame
from carctl.telemetry.stats import TelemetryStats
from carctl.web.app import create_app
from carctl.web.feed import CarView, feed
from carctl.web.hub import HudHub
from carctl.web.hudtoken import hud_token
from carctl.web.runs import add_runs_routes, runs_settings
from carctl.web.serve import bound_port, hud_url, start_site
from carctl.web.tls import server_context


@dataclass
class HudService:
    """A running HUD; ``close()`` is safe to call twice."""

    hub: HudHub
    runner: web.AppRunner | None
    feeder: asyncio.Task[None] | None
    url: str
    port: int

    async def close(self) -> None:
        """Stop the feed, then the site (closing the websockets lets any dead-man go)."""
        feeder, self.feeder = self.feeder, None
        await cancel_and_wait(feeder)
        runner, self.runner = self.runner, None
        if runner is not None:
            await runner.cleanup()


async def start_hud(
    config: Config,
    store: ParamStore,
    runtime: CarView,
    clock: Clock,
    frame: Callable[[], TelemetryFrame] | None = None,
) -> HudService:
    """Serve the HUD for ``runtime`` on ``[web] host:port``; raises OSError if it cannot bind
    and ConfigError when the token file or the TLS files are unusable.

    The heartbeats go to the runtime's dead-man source and are judged on ``clock``, the
    clock the safety supervisor uses.
    """
    w = config.web
    token, _ = hud_token(config)  # configured, or kept under data_dir since the first start
    tls = server_context(config)  # before binding: a bad certificate fails the start cleanly
    hub = HudHub(scan_points=w.scan_points, clock=clock.now)
    app = create_app(
        hub,
        store=store,
        token=token,
        allowed_origins=w.allowed_origins or None,
        presets_dir=w.resolved_presets_dir(config.paths),
        on_heartbeat=runtime.heartbeat.beat,
        on_release=runtime.heartbeat.release,
        clock=clock.now,
        telemetry_hz=w.telemetry_hz,
        scan_hz=w.scan_hz,
    )
    add_runs_routes(app, runs_settings(config, runtime.recorder))
    runner = await start_site(app, w.host, w.port, tls)
    port = bound_port(runner)
    feeder = asyncio.create_task(
        feed(hub, runtime, TelemetryStats.for_config(config), w.feed_interval, frame),
        name="hud feed",
    )
    url = hud_url(w.host, port, token, tls=tls is not None)
    return HudService(hub, runner, feeder, url, port)
