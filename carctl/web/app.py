"""create_app: the HUD's aiohttp application, run inside the car's own event loop.

The loop is the car's, so every request is screened before it costs anything: the
client's rate (429, then the connection is closed), the number of requests in flight
(503), the Origin, and the token — everything but the page and its static files needs one,
and everything that changes something needs the driver's. Handlers then do bounded work
or hand it to a thread or a process. No client input ever reaches the log as a traceback:
a handler that fails answers 500 and leaves one rate-limited line.

Everything handlers share is on typed ``web.AppKey``s (no module globals, so tests can run
several apps side by side). The store subscription is a cleanup context: subscribed when the
app starts, unsubscribed when it stops. Shutdown closes every websocket with "going away",
releasing any held dead-man.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any

from aiohttp import WSCloseCode, web

from carctl.params import LiveParams, ParamStore
from carctl.web import api
from carctl.web.answers import refusal, refusal_response, secure
from carctl.web.auth import Role, require_role
from carctl.web.car_view import DeadmanSink
from carctl.web.hub import HudHub
from carctl.web.keys import (
    CLIENTS,
    DRIVE,
    GUARDS,
    HUB,
    SETTINGS,
    STORE,
    Clients,
    Drive,
    Guards,
    HudSettings,
)
from carctl.web.limits import AddressLimiter, ClientLog, Verdict
from carctl.web.strict_json import BadInput, one_line
from carctl.web.ws import websocket

# aiohttp's own loggers: a malformed request line or header logs a traceback there.
AIOHTTP_LOGGERS = ("aiohttp.server", "aiohttp.web", "aiohttp.websocket")
log = logging.getLogger("carctl.web")
DRIVER_READS = ("/api/runs",)  # reads that need the driver's token: files, reports
DISCONNECT_DELAY = 1.0  # s a client over its rate past the grace waits for its 429

Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]


def _public(request: web.Request) -> bool:
    """The page and its static files; the websocket authenticates in-band."""
    path = request.path
    return path == "/" or path.startswith("/static/")


async def _over_rate(request: web.Request, verdict: Verdict, wait: float) -> web.Response | None:
    """A client over its rate waits for its turn (a flood that waits for its answers cannot
    flood); one over it for longer than the grace is answered 429 after a second and
    disconnected. None: its turn has come, handle the request."""
    guards, hub = request.app[GUARDS], request.app[HUB]
    limits = request.app[SETTINGS].limits
    full = guards.waiting >= limits.max_waiting  # then no waiting: closed at once
    disconnect = verdict is Verdict.DISCONNECT or full
    if not full:
        guards.waiting += 1
        try:
            await asyncio.sleep(DISCONNECT_DELAY if disconnect else wait)
        finally:
            guards.waiting -= 1
    if not disconnect:
        hub.counters.http_throttled += 1
        return None
    hub.counters.http_disconnected += 1
    response = refusal_response(
        429,
        f"too many requests (at most {limits.http_rate:g}/s)",
        {"Retry-After": str(max(1, math.ceil(wait))), "Connection": "close"},
    )
    response.force_close()
    return response


@web.middleware
async def _guard(request: web.Request, handler: Handler) -> web.StreamResponse:
    """Rate, load and failures: cheap checks first, a one-line 500 for any bug."""
    app = request.app
    guards, hub, limits = app[GUARDS], app[HUB], app[SETTINGS].limits
    verdict, wait = guards.http.take(request.remote or "")
    if verdict is not Verdict.OK:
        refused = await _over_rate(request, verdict, wait)
        if refused is not None:
            return refused
    if request.path == "/ws":  # websockets are capped and rated on their own
        return await handler(request)
    if guards.in_flight >= limits.max_in_flight:
        hub.counters.http_busy += 1
        raise refusal(web.HTTPServiceUnavailable, "busy: try again in a moment")
    guards.in_flight += 1
    try:
        return await handler(request)
    except web.HTTPException as exc:
        if exc.status in (401, 403):
            hub.counters.http_unauthorized += 1
        raise
    except BadInput as exc:
        hub.counters.bad_input += 1
        raise refusal(web.HTTPBadRequest, str(exc)) from None
    except (asyncio.CancelledError, ConnectionError):
        raise
    except Exception as exc:  # a bug must cost one request, never the car's log or loop
        hub.counters.internal_errors += 1
        guards.client_log.warning(
            "HUD request %s %s failed: %s",
            request.method,
            one_line(request.path, 80),
            one_line(f"{type(exc).__name__}: {exc}"),
        )
        raise refusal(web.HTTPInternalServerError, "internal error") from None
    finally:
        guards.in_flight -= 1


@web.middleware
async def _access(request: web.Request, handler: Handler) -> web.StreamResponse:
    """Origin for the API and the websocket; a token for every API call."""
    if _public(request):
        return await handler(request)
    settings = request.app[SETTINGS]
    if not settings.origins.ok(request):
        request.app[HUB].counters.origin_refused += 1
        raise refusal(web.HTTPForbidden, "origin not allowed")
    if request.path.startswith("/api/"):
        reading = request.method in ("GET", "HEAD")
        driver_read = request.path.startswith(DRIVER_READS)
        needed = Role.SPECTATOR if reading and not driver_read else Role.DRIVER
        require_role(request, settings.tokens, needed)
    return await handler(request)


@web.middleware
async def _security_headers(request: web.Request, handler: Handler) -> web.StreamResponse:
    response = await handler(request)
    if not response.prepared:
        secure(response)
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


class _OneLineFilter(logging.Filter):
    """aiohttp's tracebacks for malformed requests become one rate-limited line."""

    def __init__(self, client_log: ClientLog) -> None:
        super().__init__()
        self.client_log = client_log

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.WARNING and not record.exc_info:
            return True  # aiohttp's own debug lines, when asked for
        exc = record.exc_info[1] if record.exc_info else None
        detail = f": {type(exc).__name__}: {exc}" if exc is not None else ""
        text = one_line(record.getMessage() + detail)
        self.client_log.log(record.levelno, "HUD client: %s", text)
        return False


async def _one_line_aiohttp_logs(app: web.Application) -> AsyncIterator[None]:
    flt = _OneLineFilter(app[GUARDS].client_log)
    loggers = [logging.getLogger(name) for name in AIOHTTP_LOGGERS]
    for logger in loggers:
        logger.addFilter(flt)
    try:
        yield
    finally:
        for logger in loggers:
            logger.removeFilter(flt)


async def _close_clients(app: web.Application) -> None:
    sockets = list(app[CLIENTS].sockets)
    await asyncio.gather(
        *(ws.close(code=WSCloseCode.GOING_AWAY, message=b"server shutdown") for ws in sockets),
        return_exceptions=True,
    )


def create_app(
    hub: HudHub,
    *,
    store: ParamStore,
    settings: HudSettings,
    drive: DeadmanSink | None = None,
) -> web.Application:
    """The HUD app. ``drive`` gets the held dead-man's beats and let-gos (None: this HUD
    never drives, e.g. a replay)."""
    if not settings.tokens.driver:
        raise ValueError("the HUD needs a token")
    limits = settings.limits
    app = web.Application(
        middlewares=[_guard, _access, _security_headers], client_max_size=api.MAX_BODY
    )
    app[HUB] = hub
    app[STORE] = store
    app[CLIENTS] = Clients()
    app[SETTINGS] = settings
    app[DRIVE] = Drive(drive)
    app[GUARDS] = Guards(
        http=AddressLimiter(limits.http_rate, 2.0 * limits.http_rate, grace=limits.throttle_grace),
        client_log=ClientLog(log),
    )
    app.cleanup_ctx.append(_param_echo)
    app.cleanup_ctx.append(_one_line_aiohttp_logs)
    app.on_shutdown.append(_close_clients)
    api.add_routes(app)
    app.router.add_get("/ws", websocket)
    return app
