"""The HUD as one service of the car's process: app, site and feed started together and
stopped together, from the ``[web]`` configuration."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass

from aiohttp import web

from carctl.clock import Clock
from carctl.config import Config, WebConfig
from carctl.files import sweep_temp_folder
from carctl.params import ParamStore
from carctl.tasks import cancel_and_wait
from carctl.telemetry import TelemetryFrame
from carctl.telemetry.stats import TelemetryStats
from carctl.web.app import create_app
from carctl.web.auth import OriginRule, Tokens, machine_names
from carctl.web.car_view import CarView
from carctl.web.feed import feed
from carctl.web.hub import HudHub
from carctl.web.hudtoken import hud_token
from carctl.web.keys import HudLimits, HudSettings
from carctl.web.runs import add_runs_routes, runs_settings
from carctl.web.site import bound_port, hud_url, start_site
from carctl.web.tls import server_context


@dataclass
class HudService:
    """A running HUD; ``close()`` is safe to call twice."""

    hub: HudHub
    runner: web.AppRunner | None
    feeder: asyncio.Task[None] | None
    url: str
    port: int
    spectator_url: str = ""

    async def close(self) -> None:
        """Stop the feed, then the site (closing the websockets lets any dead-man go)."""
        feeder, self.feeder = self.feeder, None
        await cancel_and_wait(feeder)
        runner, self.runner = self.runner, None
        if runner is not None:
            await runner.cleanup()


def hud_limits(w: WebConfig) -> HudLimits:
    """The ``[web]`` keys that bound what a client may cost the loop."""
    return HudLimits(
        max_clients=w.max_clients,
        max_connections=w.max_connections,
        ws_rate=w.ws_rate,
        http_rate=w.http_rate,
        auth_timeout=w.auth_timeout,
        idle_timeout=w.idle_timeout,
        report_jobs=w.report_jobs,
        record_debounce=w.record_debounce,
    )


def hud_settings(config: Config, token: str, clock: Callable[[], float]) -> HudSettings:
    """The app's settings from ``[web]``; the page's own origin is the server's addresses
    and names, unless ``allowed_origins`` lists them."""
    w = config.web
    presets = w.resolved_presets_dir(config.paths)
    sweep_temp_folder(presets, min_age=60.0)  # left by a kill -9 during a preset save
    return HudSettings(
        tokens=Tokens(token, w.spectator_token),
        presets_dir=presets,
        origins=OriginRule.of(w.allowed_origins, machine_names(w.host)),
        clock=clock,
        telemetry_hz=w.telemetry_hz,
        scan_hz=w.scan_hz,
        limits=hud_limits(w),
    )


async def start_hud(
    config: Config,
    store: ParamStore,
    car: CarView,
    clock: Clock,
    frame: Callable[[], TelemetryFrame] | None = None,
) -> HudService:
    """Serve the HUD for ``car`` on ``[web] host:port``; raises OSError if it cannot bind
    and ConfigError when the token file or the TLS files are unusable.

    The heartbeats go to the car's dead-man source and are judged on ``clock``, the clock
    the safety supervisor uses.
    """
    w = config.web
    token, _ = hud_token(config)  # configured, or kept under data_dir since the first start
    tls = server_context(config)  # before binding: a bad certificate fails the start cleanly
    hub = HudHub(scan_points=w.scan_points, clock=clock.now)
    app = create_app(hub, store=store, settings=hud_settings(config, token, clock.now), drive=car)
    add_runs_routes(app, runs_settings(config, car.record_switch()))
    runner = await start_site(app, w.host, w.port, tls)
    port = bound_port(runner)
    feeder = asyncio.create_task(
        feed(hub, car, TelemetryStats.for_config(config), w.feed_interval, frame),
        name="hud feed",
    )
    url = hud_url(w.host, port, token, tls=tls is not None)
    spectators = hud_url(w.host, port, w.spectator_token, tls=tls is not None)
    return HudService(hub, runner, feeder, url, port, spectators if w.spectator_token else "")
