"""The HUD websocket: newest values out, dead-man heartbeats and parameter edits in.

Nothing is sent before the client has shown a token: its first message must be
``{"type": "auth", "token": …}`` (or any message carrying a valid ``token``), within
``auth_timeout``; anything else closes the socket with code 4001. Then one sender task per
client sends the newest telemetry (capped at ``telemetry_hz``), the newest thinned scan
(capped at ``scan_hz``), parameter echoes and the safety events; it never queues, so a slow
client skips frames. Incoming messages are rate-limited per socket (throttled, then closed
with 1008); malformed ones are dropped and counted — a bad message never reaches the car.
Parameter changes are saved by a per-client task, so a slow disk never holds up the same
client's dead-man heartbeats.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
from dataclasses import dataclass
from typing import Any

from aiohttp import WSMsgType, web

from carctl import params as P
from carctl.tasks import cancel_and_wait
from carctl.web.answers import refusal
from carctl.web.auth import Role
from carctl.web.hub import HudHub, dumps
from carctl.web.keys import CLIENTS, DRIVE, GUARDS, HUB, SETTINGS, STORE, HudSettings
from carctl.web.limits import TokenBucket, Verdict
from carctl.web.strict_json import BadInput, loads_object, one_line

MAX_MESSAGE = 16 * 1024
MAX_CHANGES = 64
CLOSE_UNAUTHORIZED = 4001  # application close code: no valid token
CLOSE_POLICY = 1008  # over the message rate
# After our close frame the connection is cut at once, without waiting for the client's
# answer: a flood client that never reads must not keep the server parsing its frames.
CLOSE_TIMEOUT = 0.0
_client_ids = itertools.count(1)


class Malformed(Exception):
    """A websocket message that is not what the protocol allows."""


def parse(text: str) -> dict[str, Any]:
    try:
        msg = loads_object(text)
    except BadInput as exc:
        raise Malformed(str(exc)) from None
    if not isinstance(msg.get("type"), str):
        raise Malformed("not an object with a type")
    return msg


@dataclass
class Session:
    """One authenticated client."""

    ws: web.WebSocketResponse
    client: str
    role: Role

    async def send(self, msg: dict[str, Any]) -> None:
        await self.ws.send_str(dumps(msg))

    async def refuse(self, hub: HudHub, msg: dict[str, Any], why: str) -> None:
        hub.counters.refused_messages += 1
        await self.send(
            {"type": "refused", "of": msg.get("type"), "id": msg.get("id"), "reason": why}
        )


class _Sender:
    """One client's view of the hub: which versions it has sent, when its caps lift."""

    def __init__(self, ws: web.WebSocketResponse, hub: HudHub, settings: HudSettings) -> None:
        self.ws, self.hub, self.settings = ws, hub, settings
        self.sent_tel = self.sent_scan = self.sent_params = self.sent_events = -1
        self.next_tel = self.next_scan = 0.0

    async def run(self) -> None:
        """Newest of each kind, rate-capped; versions already sent are never sent again."""
        loop = asyncio.get_running_loop()
        seen = -1
        try:
            while not self.ws.closed:
                seen = await self.hub.wait_newer(seen)
                wake = await self._round(loop.time())
                if wake is not None:
                    # Something newer is held back by a rate cap: look again when it lifts.
                    await asyncio.sleep(max(0.0, wake - loop.time()))
                    seen = -1
        except (ConnectionResetError, RuntimeError):
            return  # the client went away; the receive loop notices and cleans up

    async def _round(self, now: float) -> float | None:
        hub, settings = self.hub, self.settings
        if hub.params_version != self.sent_params:
            self.sent_params = hub.params_version
            await self.ws.send_str(hub.params_text())
        if hub.events_version != self.sent_events:
            self.sent_events = hub.events_version
            await self.ws.send_str(hub.events_text())
        if hub.telemetry_version != self.sent_tel and now >= self.next_tel:
            text = hub.telemetry_text()
            if text is not None:
                if self.sent_tel >= 0:
                    hub.counters.frames_skipped += hub.telemetry_version - self.sent_tel - 1
                self.sent_tel = hub.telemetry_version
                self.next_tel = now + 1.0 / settings.telemetry_hz
                await self.ws.send_str(text)
                hub.counters.frames_sent += 1
        if hub.scan_version != self.sent_scan and now >= self.next_scan:
            frame = hub.scan_text()
            if frame is not None:
                self.sent_scan = hub.scan_version
                self.next_scan = now + 1.0 / settings.scan_hz
                await self.ws.send_str(frame)
        waits = []
        if hub.telemetry_version != self.sent_tel:
            waits.append(self.next_tel)
        if hub.scan_version != self.sent_scan:
            waits.append(self.next_scan)
        return min(waits) if waits else None


class _ParamWorker:
    """Saves one client's parameter changes in order, one at a time, off its receive loop."""

    def __init__(self, session: Session, request: web.Request, limit: int) -> None:
        self.session, self.request = session, request
        self.queue: asyncio.Queue[dict[str, Any]] = asyncio.Queue(limit)
        self.task = asyncio.create_task(self._run(), name=f"ws params {session.client}")

    def submit(self, msg: dict[str, Any]) -> bool:
        try:
            self.queue.put_nowait(msg)
        except asyncio.QueueFull:
            return False
        return True

    async def _run(self) -> None:
        while True:
            msg = await self.queue.get()
            try:
                await self._apply(msg)
            except (ConnectionResetError, RuntimeError):
                return

    async def _apply(self, msg: dict[str, Any]) -> None:
        store, hub, s = self.request.app[STORE], self.request.app[HUB], self.session
        try:
            if msg["type"] == "param":
                accepted = await store.update_async(msg["changes"], source=f"hud {s.client}")
                await s.send({"type": "accepted", "id": msg.get("id"), "values": accepted})
            else:
                await store.reset_async(msg["names"])
        except P.ParamError as exc:
            await s.refuse(hub, msg, one_line(str(exc)))
        except OSError as exc:  # the parameter file could not be written: nothing applied
            await s.refuse(hub, msg, f"not saved, nothing applied: {exc.strerror or exc}")


def _check_edit(msg: dict[str, Any]) -> None:
    if msg["type"] == "param":
        changes = msg.get("changes")
        if not isinstance(changes, dict) or not changes or len(changes) > MAX_CHANGES:
            raise Malformed("param needs changes: {name: value} (1-64 of them)")
        return
    names = msg.get("names")
    if not (
        isinstance(names, list)
        and 0 < len(names) <= MAX_CHANGES
        and all(isinstance(n, str) for n in names)
    ):
        raise Malformed("reset needs names: [...]")


async def _handle(
    session: Session, request: web.Request, params: _ParamWorker, msg: dict[str, Any]
) -> None:
    hub, settings = request.app[HUB], request.app[SETTINGS]
    kind = msg["type"]
    if kind == "ping":
        await session.send({"type": "pong", "id": msg.get("id")})
        return
    if kind == "auth":
        return  # already authenticated (a page re-sending its token)
    if kind not in ("deadman", "param", "reset"):
        raise Malformed(f"unknown type {one_line(kind, 40)!r}")
    if session.role is not Role.DRIVER:
        await session.refuse(hub, msg, "the spectator token can only watch")
        return
    if kind == "deadman":
        held = msg.get("held")
        if not isinstance(held, bool):
            raise Malformed("deadman needs held: true/false")
        sink = request.app[DRIVE].sink
        if sink is None:
            await session.refuse(hub, msg, "this HUD cannot drive")
        elif not held:
            sink.release_deadman(session.client)
        elif sink.hold_deadman(session.client, settings.clock()) is False:
            await session.refuse(hub, msg, "another client holds the car")
        return
    _check_edit(msg)
    if not params.submit(msg):
        await session.refuse(hub, msg, "too many changes waiting to be saved; try again")


async def _close(ws: web.WebSocketResponse, code: int, reason: str) -> None:
    with contextlib.suppress(Exception):
        await ws.close(code=code, message=reason.encode("utf-8")[:120])


async def _authenticate(
    ws: web.WebSocketResponse, request: web.Request
) -> tuple[Session, dict[str, Any]] | None:
    """The first message must carry a valid token; until then nothing is sent."""
    settings, hub = request.app[SETTINGS], request.app[HUB]
    try:
        async with asyncio.timeout(settings.limits.auth_timeout):
            raw = await ws.receive()
    except TimeoutError:
        hub.counters.auth_refused += 1
        await _close(ws, CLOSE_UNAUTHORIZED, "no token within the time allowed")
        return None
    if raw.type in (WSMsgType.CLOSE, WSMsgType.CLOSING, WSMsgType.CLOSED, WSMsgType.ERROR):
        return None
    role = None
    msg: dict[str, Any] = {}
    if raw.type is WSMsgType.TEXT:
        with contextlib.suppress(Malformed):
            msg = parse(raw.data)
            role = settings.tokens.role(msg.get("token"))
    if role is None:
        hub.counters.auth_refused += 1
        await _close(ws, CLOSE_UNAUTHORIZED, "send {type: auth, token} first: wrong or no token")
        return None
    return Session(ws, f"hud-{next(_client_ids)}", role), msg


async def _receive(session: Session, request: web.Request, params: _ParamWorker) -> None:
    """Handle messages until the socket closes; rate-limited, each failure costs one."""
    app = request.app
    hub, limits, client_log = app[HUB], app[SETTINGS].limits, app[GUARDS].client_log
    loop = asyncio.get_running_loop()
    bucket = TokenBucket(limits.ws_rate, 2 * limits.ws_rate, loop.time(), limits.throttle_grace)
    async for raw in session.ws:
        verdict, wait = bucket.take(loop.time())
        if verdict is Verdict.DISCONNECT:
            hub.counters.ws_disconnected += 1
            await _close(session.ws, CLOSE_POLICY, "over the message rate")
            return
        if verdict is Verdict.THROTTLE:
            hub.counters.ws_throttled += 1
            await asyncio.sleep(wait)  # its turn; meanwhile TCP slows the sender down
        if raw.type is not WSMsgType.TEXT:
            hub.counters.dropped_messages += 1
            continue
        try:
            await _handle(session, request, params, parse(raw.data))
        except Malformed:
            hub.counters.dropped_messages += 1
        except (ConnectionResetError, RuntimeError):
            return
        except Exception as exc:  # a bug must cost one message, never the server or the log
            hub.counters.dropped_messages += 1
            hub.counters.internal_errors += 1
            client_log.warning(
                "HUD websocket message from %s failed: %s",
                session.client,
                one_line(f"{type(exc).__name__}: {exc}"),
            )


async def _serve(session: Session, request: web.Request, first: dict[str, Any]) -> None:
    hub, settings = request.app[HUB], request.app[SETTINGS]
    await session.send({"type": "hello", "client": session.client, "role": session.role.value})
    params = _ParamWorker(session, request, settings.limits.param_queue)
    sender = asyncio.create_task(
        _Sender(session.ws, hub, settings).run(), name=f"ws sender {session.client}"
    )
    try:
        if first.get("type") not in ("auth", None):  # the token came with a real message
            with contextlib.suppress(Malformed):
                await _handle(session, request, params, first)
        await _receive(session, request, params)
    finally:
        # Closing the tab or losing Wi-Fi releases the car at once, not after the expiry.
        sink = request.app[DRIVE].sink
        if sink is not None and session.role is Role.DRIVER:
            sink.release_deadman(session.client)
        await cancel_and_wait(sender)
        await cancel_and_wait(params.task)


async def websocket(request: web.Request) -> web.WebSocketResponse:
    hub, settings, clients = request.app[HUB], request.app[SETTINGS], request.app[CLIENTS]
    if len(clients.sockets) + clients.opening >= settings.limits.max_clients:
        hub.counters.clients_refused += 1
        raise refusal(
            web.HTTPServiceUnavailable,
            f"the HUD has {settings.limits.max_clients} clients already; close one",
        )
    # No permessage-deflate: compressing every frame for every client is loop time that
    # grows with the clients, and inflating theirs is work a client chooses for us.
    ws = web.WebSocketResponse(
        heartbeat=5.0, max_msg_size=MAX_MESSAGE, timeout=CLOSE_TIMEOUT, compress=False
    )
    clients.opening += 1
    try:
        await ws.prepare(request)
    finally:
        clients.opening -= 1
    clients.sockets.add(ws)
    hub.counters.connections += 1
    try:
        auth = await _authenticate(ws, request)
        if auth is not None:
            session, first = auth
            clients.ids[ws] = session.client
            hub.counters.clients += 1
            try:
                await _serve(session, request, first)
            finally:
                hub.counters.clients -= 1
    finally:
        clients.sockets.discard(ws)
        clients.ids.pop(ws, None)
        with contextlib.suppress(Exception):
            await ws.close()
    return ws
