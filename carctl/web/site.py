"""Serving the HUD on the running event loop (the car's process), and the URL to open.

Connections are cheap to open and the car's loop serves them, so none may linger: one
that has not sent a complete request head within ``idle_timeout`` of connecting or of its
last response is closed (aiohttp's keep-alive timer starts at the connection, so this
covers slow headers and idle sockets alike). The access log is off: a flood of requests
must not become a flood of log lines.
"""

from __future__ import annotations

import ssl
from urllib.parse import quote

from aiohttp import web

DEFAULT_IDLE_TIMEOUT = 10.0


async def start_site(
    app: web.Application,
    host: str,
    port: int,
    ssl_context: ssl.SSLContext | None = None,
    *,
    idle_timeout: float = DEFAULT_IDLE_TIMEOUT,
) -> web.AppRunner:
    """Start serving ``app`` on host:port (https with ``ssl_context``); stop it with
    ``await runner.cleanup()``."""
    runner = web.AppRunner(
        app,
        handle_signals=False,
        shutdown_timeout=2.0,
        access_log=None,
        keepalive_timeout=idle_timeout,
        max_line_size=4096,
        max_field_size=4096,
        max_headers=64,
    )
    await runner.setup()
    site = web.TCPSite(runner, host, port, ssl_context=ssl_context)
    await site.start()
    return runner


def bound_port(runner: web.AppRunner) -> int:
    """The port actually bound (useful with port 0)."""
    for addr in runner.addresses:
        if isinstance(addr, tuple) and len(addr) >= 2:
            return int(addr[1])
    raise RuntimeError("the HUD is not listening")


def hud_url(host: str, port: int, token: str, *, tls: bool = False) -> str:
    """The ready-to-open URL; the token rides in the fragment, which browsers never send."""
    shown = "127.0.0.1" if host in ("", "0.0.0.0") else host
    if ":" in shown:
        shown = f"[{shown}]"
    scheme = "https" if tls else "http"
    return f"{scheme}://{shown}:{port}/#token={quote(token, safe='')}"
