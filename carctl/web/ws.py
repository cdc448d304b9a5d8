"""The HUD websocket: newest values out, dead-man heartbeats and parameter edits in.

One sender task per client sends the newest telemetry (capped at ``telemetry_hz``), the
newest thinned scan (capped at ``scan_hz``) and parameter echoes; it never queues, so a slow
client skips frames. Incoming messages are JSON objects with a ``type``; the ones that
drive or change something carry the token. Anything malformed is dropped and counted —
a bad message never closes the socket or reaches the car.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import logging
from typing import Any

from aiohttp import WSMsgType, web

from carctl import params as P
from carctl.tasks import cancel_and_wait
from carctl.web.auth import origin_ok, token_ok
from carctl.web.hub import HudHub, dumps
from carctl.web.keys import CLIENTS, HUB, SETTINGS, STORE, HudSettings

log = logging.getLogger(__name__)
MAX_MESSAGE = 16 * 1024
_client_ids = itertools.count(1)


class Malformed(Exception):
    """A websocket message that is not what the protocol allows."""


def parse(text: str) -> dict[str, Any]:
    try:
        msg = json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        raise Malformed("not JSON") from None
    if not isinstance(msg, dict) or not isinstance(msg.get("type"), str):
        raise Malformed("not an object with a type")
    return msg


async def _send(ws: web.WebSocketResponse, msg: dict[str, Any]) -> None:
    await ws.send_str(dumps(msg))


class _Sender:
    """One client's view of the hub: which versions it has sent, when its caps lift."""

    def __init__(self, ws: web.WebSocketResponse, hub: HudHub, settings: HudSettings) -> None:
        self.ws, self.hub, self.settings = ws, hub, settings
        self.sent_tel = self.sent_scan = self.sent_params = -1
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


async def _refuse(ws: web.WebSocketResponse, hub: HudHub, msg: dict[str, Any], why: str) -> None:
    hub.counters.refused_messages += 1
    await _send(ws, {"type": "refused", "of": msg.get("type"), "id": msg.get("id"), "reason": why})


async def _handle(
    ws: web.WebSocketResponse, request: web.Request, client: str, msg: dict[str, Any]
) -> None:
    hub, settings, store = request.app[HUB], request.app[SETTINGS], request.app[STORE]
    kind = msg["type"]
    if kind == "ping":
        await _send(ws, {"type": "pong", "id": msg.get("id")})
        return
    if kind not in ("deadman", "param", "reset"):
        raise Malformed(f"unknown type {kind!r}")
    if not token_ok(msg.get("token"), settings.token):
        await _refuse(ws, hub, msg, "wrong or missing token")
        return
    if kind == "deadman":
        held = msg.get("held")
        if not isinstance(held, bool):
            raise Malformed("deadman needs held: true/false")
        if not held:
            settings.on_release(client)
        elif settings.on_heartbeat(client, settings.clock()) is False:
            await _refuse(ws, hub, msg, "another client holds the car")
        return
    try:
        if kind == "param":
            changes = msg.get("changes")
            if not isinstance(changes, dict) or not changes:
                raise Malformed("param needs changes: {name: value}")
            accepted = store.update(changes, source=f"hud {client}")
            await _send(ws, {"type": "accepted", "id": msg.get("id"), "values": accepted})
        else:
            names = msg.get("names")
            if not (isinstance(names, list) and names and all(isinstance(n, str) for n in names)):
                raise Malformed("reset needs names: [...]")
            store.reset(names)
    except P.ParamError as exc:
        await _refuse(ws, hub, msg, str(exc))
    except OSError as exc:  # the parameter file could not be written: nothing applied
        await _refuse(ws, hub, msg, f"not saved, nothing applied: {exc.strerror or exc}")


async def websocket(request: web.Request) -> web.WebSocketResponse:
    hub, settings, clients = request.app[HUB], request.app[SETTINGS], request.app[CLIENTS]
    if not origin_ok(request, settings.allowed_origins):
        raise web.HTTPForbidden(text="origin not allowed")
    ws = web.WebSocketResponse(heartbeat=5.0, max_msg_size=MAX_MESSAGE)
    await ws.prepare(request)
    client = f"hud-{next(_client_ids)}"
    clients.sockets.add(ws)
    clients.ids[ws] = client
    hub.counters.clients += 1
    hub.counters.connections += 1
    await _send(ws, {"type": "hello", "client": client})
    sender = asyncio.create_task(_Sender(ws, hub, settings).run(), name=f"ws sender {client}")
    try:
        async for raw in ws:
            if raw.type is not WSMsgType.TEXT:
                hub.counters.dropped_messages += 1
                continue
            try:
                await _handle(ws, request, client, parse(raw.data))
            except Malformed as exc:
                hub.counters.dropped_messages += 1
                log.debug("dropped a websocket message from %s: %s", client, exc)
            except (ConnectionResetError, RuntimeError):
                break
            except Exception:  # a bug must cost one message, never the server
                hub.counters.dropped_messages += 1
                log.exception("websocket message from %s failed", client)
    finally:
        # Closing the tab or losing Wi-Fi releases the car at once, not after the expiry.
        settings.on_release(client)
        await cancel_and_wait(sender)
        clients.sockets.discard(ws)
        clients.ids.pop(ws, None)
        hub.counters.clients -= 1
        with contextlib.suppress(Exception):
            await ws.close()
    return ws
