"""Serving the HUD on the running event loop (the car's process), and the URL to open.

The loop is the car's, so even accepting a connection is bounded:

* at most :data:`ACCEPTS_PER_TURN` connections are accepted per turn of the loop (the
  listen backlog); a connection storm waits in the kernel, not in the control loop;
* a connection is refused at once — before a byte of HTTP is parsed, before aiohttp
  builds anything for it — when ``max_connections`` are open, or while its address is
  over its request rate (:meth:`AddressLimiter.banned`). Up to that cap connections are
  welcome: an idle one costs a little memory and no CPU, and turning them away would only
  make a flooding client reconnect in a loop;
* one that has not sent a complete request head within ``idle_timeout`` of connecting
  or of its last response is closed (aiohttp's keep-alive timer starts with the
  connection, so this covers slow headers and idle sockets alike).

The access log is off: a flood of requests must not become a flood of log lines.
"""

from __future__ import annotations

import asyncio
import ssl
from collections.abc import Callable
from dataclasses import dataclass
from urllib.parse import quote

from aiohttp import web

from carctl.web.hub import HubCounters
from carctl.web.keys import GUARDS, HUB, SETTINGS
from carctl.web.limits import AddressLimiter

ACCEPTS_PER_TURN = 16


@dataclass
class ConnectionGate:
    """Who may open one more connection."""

    limiter: AddressLimiter
    counters: HubCounters
    max_connections: int = 512
    open: int = 0

    def admit(self, address: str) -> bool:
        if self.open >= self.max_connections or self.limiter.banned(address):
            self.counters.connections_refused += 1
            return False
        self.open += 1
        return True

    def release(self) -> None:
        self.open -= 1


class _GateProtocol(asyncio.Protocol):
    """In front of aiohttp's handler: lets it see a connection only once admitted."""

    def __init__(self, make: Callable[[], asyncio.Protocol], gate: ConnectionGate) -> None:
        self.make, self.gate = make, gate
        self.inner: asyncio.Protocol | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        peer = transport.get_extra_info("peername")
        address = str(peer[0]) if isinstance(peer, tuple) and peer else ""
        if not self.gate.admit(address):
            transport.abort()  # type: ignore[attr-defined]
            return
        self.inner = self.make()
        self.inner.connection_made(transport)

    def data_received(self, data: bytes) -> None:
        if self.inner is not None:
            self.inner.data_received(data)

    def eof_received(self) -> bool | None:
        return self.inner.eof_received() if self.inner is not None else None

    def connection_lost(self, exc: Exception | None) -> None:
        inner, self.inner = self.inner, None
        if inner is not None:
            self.gate.release()
            inner.connection_lost(exc)

    def pause_writing(self) -> None:
        if self.inner is not None:
            self.inner.pause_writing()

    def resume_writing(self) -> None:
        if self.inner is not None:
            self.inner.resume_writing()


class GatedSite(web.BaseSite):
    """A TCP site whose connections pass a :class:`ConnectionGate` first."""

    def __init__(
        self,
        runner: web.BaseRunner,
        host: str,
        port: int,
        gate: ConnectionGate,
        ssl_context: ssl.SSLContext | None = None,
    ) -> None:
        super().__init__(runner, ssl_context=ssl_context, backlog=ACCEPTS_PER_TURN)
        self._host, self._port, self._gate = host, port, gate

    @property
    def name(self) -> str:
        scheme = "https" if self._ssl_context else "http"
        return f"{scheme}://{self._host or '0.0.0.0'}:{self._port}"

    async def start(self) -> None:
        await super().start()
        server = self._runner.server
        assert server is not None
        gate = self._gate
        self._server = await asyncio.get_running_loop().create_server(
            lambda: _GateProtocol(server, gate),
            self._host,
            self._port,
            ssl=self._ssl_context,
            backlog=self._backlog,
        )


async def start_site(
    app: web.Application,
    host: str,
    port: int,
    ssl_context: ssl.SSLContext | None = None,
) -> web.AppRunner:
    """Start serving ``app`` (from :func:`carctl.web.app.create_app`) on host:port (https
    with ``ssl_context``); stop it with ``await runner.cleanup()``."""
    limits = app[SETTINGS].limits
    runner = web.AppRunner(
        app,
        handle_signals=False,
        shutdown_timeout=2.0,
        access_log=None,
        keepalive_timeout=limits.idle_timeout,
        max_line_size=4096,
        max_field_size=4096,
        max_headers=64,
    )
    await runner.setup()
    gate = ConnectionGate(
        app[GUARDS].http,
        app[HUB].counters,
        max_connections=limits.max_connections,
    )
    await GatedSite(runner, host, port, gate, ssl_context).start()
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
