"""create_app: the HUD's aiohttp application, run inside the car's own event loop.

Everything handlers share is on typed ``web.AppKey``s (no module globals, so tests can run
several apps side by side). The store subscription is a cleanup context: subscribed when the
app starts, unsubscribed when it stops, so a stopped HUD never holds on to the store.
Shutdown closes every websocket with "going away", releasing any held dead-man.
"""

from __future__ import annotations

import time
from collections.abc import AsyncIterator, Callable, Iterable
from pathlib import Path
from typing import Any

from aiohttp import WSCloseCode, web

from carctl.params import LiveParams, ParamStore
from carctl.web import api
from carctl.web.hub import HudHub
from carctl.web.keys import CLIENTS, HUB, SETTINGS, STORE, Clients, HudSettings
from carctl.web.ws import websocket

CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data:; connect-src 'self'; frame-ancestors 'none'"
)


def _ignore_release(client: str) -> None:
    """Default release sink: heartbeats simply stop and expire."""


@web.middleware
async def _security_headers(
    request: web.Request, handler: Callable[[web.Request], Any]
) -> web.StreamResponse:
    response: web.StreamResponse = await handler(request)
    if not response.prepared:
        response.headers.setdefault("Content-Security-Policy", CSP)
        response.headers.setdefault("X-Content-Type-Options", "nosniff")
        response.headers.setdefault("Referrer-Policy", "no-referrer")
    return response


async def _param_echo(app: web.Application) -> AsyncIterator[None]:
    """Echo every accepted parameter change (from any source) to every client."""
    hub, store = app[HUB], app[STORE]
    hub.publish_params(api.flat_values(store.current), {}, "start")

    def echo(new: LiveParams, flat: dict[str, Any]) -> None:
        before = hub.params
        changed = {k: v for k, v in flat.items() if before.get(k) != v}
        hub.publish_params(flat, changed, "store")

    unsubscribe = store.subscribe(echo)
    try:
        yield
    finally:
        unsubscribe()


async def _close_clients(app: web.Application) -> None:
    for ws in list(app[CLIENTS].sockets):
        await ws.close(code=WSCloseCode.GOING_AWAY, message=b"server shutdown")


def create_app(
    hub: HudHub,
    *,
    store: ParamStore,
    token: str,
    allowed_origins: Iterable[str] | None = None,
    presets_dir: Path,
    on_heartbeat: Callable[[str, float], object],
    on_release: Callable[[str], object] = _ignore_release,
    clock: Callable[[], float] = time.monotonic,
    telemetry_hz: float = 30.0,
    scan_hz: float = 15.0,
) -> web.Application:
    """The HUD app. ``on_heartbeat(client, now)`` gets every held dead-man beat (a ``False``
    return means another client holds the car); ``on_release(client)`` a let-go or a
    closed socket. ``allowed_origins`` None means the page's own host only."""
    if not token:
        raise ValueError("the HUD needs a token")
    origins = (
        None
        if allowed_origins is None
        else frozenset(o.rstrip("/").lower() for o in allowed_origins)
    )
    app = web.Application(middlewares=[_security_headers], client_max_size=api.MAX_BODY)
    app[HUB] = hub
    app[STORE] = store
    app[CLIENTS] = Clients()
    app[SETTINGS] = HudSettings(
        token=token,
        allowed_origins=origins,
        presets_dir=presets_dir,
        on_heartbeat=on_heartbeat,
        on_release=on_release,
        clock=clock,
        telemetry_hz=telemetry_hz,
        scan_hz=scan_hz,
    )
    app.cleanup_ctx.append(_param_echo)
    app.on_shutdown.append(_close_clients)
    api.add_routes(app)
    app.router.add_get("/ws", websocket)
    return app
