"""Every refusal of the HUD, as a stranger on the Wi-Fi meets it: the status and its reason,
nothing applied, nothing streamed, and never a traceback in the log."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import aiohttp
import pytest
from aiohttp import web

from carctl.params import LiveParams, ParamStore
from carctl.web import HudHub, create_app
from carctl.web.keys import CLIENTS, HUB
from carctl.web.limits import AddressLimiter, TokenBucket, Verdict
from carctl.web.site import bound_port, start_site
from tests.hud_fixtures import (
    SPECTATOR,
    TOKEN,
    Hud,
    RecordingSink,
    authed,
    publish_forever,
    running_hud,
    settings_for,
)

AUTH = {"Authorization": f"Bearer {TOKEN}"}
WATCH = {"Authorization": f"Bearer {SPECTATOR}"}
READS = ("/api/params/schema", "/api/params", "/api/presets", "/api/stats")


async def _reason(r: aiohttp.ClientResponse) -> str:
    body = await r.json()
    assert body["ok"] is False and "\n" not in body["reason"]
    return str(body["reason"])


def _no_tracebacks(caplog: pytest.LogCaptureFixture) -> None:
    for record in caplog.records:
        assert record.exc_info is None, record.getMessage()
        assert "Traceback" not in record.getMessage()
        assert "\n" not in record.getMessage()


async def test_every_read_needs_a_token_but_the_page(tmp_path: Path) -> None:
    async with running_hud(tmp_path) as hud:
        for path in ("/", "/static/hud.js", "/static/vendor/uplot/uPlot.min.css"):
            assert (await hud.client.get(path)).status == 200, path
        for path in READS:
            r = await hud.client.get(path)
            assert r.status == 401 and "token is required" in await _reason(r), path
            r = await hud.client.get(path, headers={"Authorization": "Bearer wrong-token"})
            assert r.status == 403 and await _reason(r) == "wrong token", path
            assert (await hud.client.get(path, headers=WATCH)).status == 200, path
            assert (await hud.client.get(path, headers=AUTH)).status == 200, path


async def test_the_spectator_token_changes_nothing(tmp_path: Path) -> None:
    async with running_hud(tmp_path) as hud:
        before = hud.store.current
        for path, body in (
            ("/api/params", {"max_speed": 3.0}),
            ("/api/params/reset", {}),
            ("/api/presets/hall", None),
        ):
            r = await hud.client.post(path, json=body, headers=WATCH)
            assert r.status == 403 and "only watch" in await _reason(r), path
        async with hud.client.ws_connect("/ws") as ws:
            assert (await authed(ws, SPECTATOR))["role"] == "spectator"
            for msg in (
                {"type": "deadman", "held": True},
                {"type": "param", "id": 1, "changes": {"max_speed": 3.0}},
                {"type": "reset", "id": 2, "names": ["wall_following"]},
            ):
                await ws.send_json(msg)
                while (answer := await ws.receive_json(timeout=3.0))["type"] != "refused":
                    pass
                assert "only watch" in answer["reason"] and answer["of"] == msg["type"]
        assert hud.store.current == before
        assert hud.beats == []
        assert not (tmp_path / "presets").exists()


async def test_a_websocket_gets_nothing_before_its_token(tmp_path: Path) -> None:
    """Telemetry flows, yet a socket that has not authenticated receives none of it: its
    ping is not answered, and it is closed with 4001 and the reason."""
    async with running_hud(tmp_path, auth_timeout=0.3) as hud:
        publisher = asyncio.create_task(publish_forever(hud.hub, hz=50.0))
        try:
            for first in ('{"type": "ping", "id": 1}', "not json", '{"type": "auth"}', None):
                async with hud.client.ws_connect("/ws") as ws:
                    if first is not None:
                        await ws.send_str(first)
                    msg = await ws.receive(timeout=5.0)  # None: the auth timeout closes it
                    assert msg.type is aiohttp.WSMsgType.CLOSE, msg
                    assert msg.data == 4001 and "token" in msg.extra
            assert hud.hub.counters.telemetry_published > 0
            assert hud.hub.counters.frames_sent == 0
            assert hud.hub.counters.auth_refused == 4
        finally:
            publisher.cancel()


async def test_the_client_cap(tmp_path: Path) -> None:
    async with running_hud(tmp_path, max_clients=2) as hud:
        first = await hud.client.ws_connect("/ws")
        second = await hud.client.ws_connect("/ws")
        with pytest.raises(aiohttp.WSServerHandshakeError) as err:
            await hud.client.ws_connect("/ws")
        assert err.value.status == 503
        assert hud.hub.counters.clients_refused == 1
        await first.close()
        async with asyncio.timeout(3.0):  # a place is free again once the first has gone
            while len(_clients(hud)) > 1:  # noqa: ASYNC110 - no event for a socket's end
                await asyncio.sleep(0.01)
        async with hud.client.ws_connect("/ws") as third:
            await authed(third)
        await second.close()


@contextlib.asynccontextmanager
async def real_site(tmp_path: Path, **limits: Any) -> AsyncIterator[tuple[web.Application, int]]:
    """The HUD as `carctl run` serves it (start_site), not aiohttp's test server."""
    app = create_app(
        HudHub(),
        store=ParamStore(),
        settings=settings_for(tmp_path, **limits),
        drive=RecordingSink(),
    )
    runner = await start_site(app, "127.0.0.1", 0)
    try:
        yield app, bound_port(runner)
    finally:
        await runner.cleanup()


def _clients(hud: Hud) -> set[Any]:
    app = hud.client.server.app
    assert app is not None
    return app[CLIENTS].sockets


async def test_a_message_flood_is_throttled_then_disconnected(tmp_path: Path) -> None:
    """5 messages/s allowed (10 at once): a client sending hundreds is made to wait for
    its turn, then closed with 1008 once it has stayed over the rate for the grace."""
    async with running_hud(tmp_path, ws_rate=5.0, throttle_grace=0.3) as hud:
        async with hud.client.ws_connect("/ws") as ws:
            await authed(ws)
            for i in range(200):
                await ws.send_json({"type": "ping", "id": i})
            pongs = 0
            while True:
                msg = await ws.receive(timeout=10.0)
                if msg.type is not aiohttp.WSMsgType.TEXT:
                    break
                pongs += json.loads(msg.data)["type"] == "pong"
            assert msg.type is aiohttp.WSMsgType.CLOSE and msg.data == 1008
            assert "rate" in msg.extra
        c = hud.hub.counters
        assert c.ws_throttled >= 1 and c.ws_disconnected == 1
        assert 10 <= pongs < 50  # the burst and a few turns, not the 200 it asked for


async def test_a_request_flood_waits_then_is_cut_off(tmp_path: Path) -> None:
    async with running_hud(tmp_path, http_rate=5.0, throttle_grace=0.3) as hud:
        statuses: list[int] = []
        loop = asyncio.get_running_loop()
        start = loop.time()
        for _ in range(30):
            r = await hud.client.get("/api/params", headers=AUTH)
            statuses.append(r.status)
            if r.status == 429:
                assert "too many requests" in await _reason(r)
                assert r.headers["Connection"] == "close" and "Retry-After" in r.headers
                break
        # The first 10 at once, the next ones paced at 5/s, then cut off: a sequential
        # flood gets a handful of answers a second, never hundreds.
        assert statuses[:10] == [200] * 10 and statuses[-1] == 429
        assert len(statuses) < 20
        assert loop.time() - start >= 0.3
        c = hud.hub.counters
        assert c.http_throttled >= 1 and c.http_disconnected == 1


def test_a_bucket_paces_and_forgets() -> None:
    bucket = TokenBucket(rate=10.0, burst=2.0, now=0.0, grace=1.0)
    assert bucket.take(0.0) == (Verdict.OK, 0.0)
    assert bucket.take(0.0) == (Verdict.OK, 0.0)
    verdict, wait = bucket.take(0.0)
    assert verdict is Verdict.THROTTLE and wait == pytest.approx(0.1)
    verdicts = [bucket.take(i / 100.0)[0] for i in range(1, 101)]  # 100/s against 10/s
    assert Verdict.THROTTLE in verdicts[:50]
    assert verdicts[-1] is Verdict.DISCONNECT  # still over the rate after the grace
    assert bucket.take(5.0)[0] is Verdict.OK  # back under the rate: forgiven
    limiter = AddressLimiter(1.0, 1.0, max_addresses=4, clock=lambda: 0.0)
    for i in range(10):
        limiter.take(f"10.0.0.{i}")
    assert len(limiter._buckets) <= 4  # the table is bounded


async def test_origin_is_the_servers_own_not_the_host_header(tmp_path: Path) -> None:
    """DNS rebinding: a page on evil.example resolving to the car sends Host and Origin
    evil.example; only the address the socket was reached at (or the machine's names,
    or the configured origins) counts."""
    async with running_hud(tmp_path) as hud:
        port = hud.client.port
        rebound = {"Host": f"evil.example:{port}", "Origin": f"http://evil.example:{port}"}
        for origin, ok in (
            (f"http://127.0.0.1:{port}", True),
            (f"http://localhost:{port}", True),  # a loopback connection's own name
            (f"http://127.0.0.1:{port + 1}", False),  # another port: another origin
            ("null", False),
        ):
            r = await hud.client.post(
                "/api/params", json={"max_speed": 4.0}, headers={**AUTH, "Origin": origin}
            )
            assert (r.status == 200) is ok, origin
        r = await hud.client.post(
            "/api/params", json={"max_speed": 3.0}, headers={**AUTH, **rebound}
        )
        assert r.status == 403 and "origin" in await _reason(r)
        with pytest.raises(aiohttp.WSServerHandshakeError) as err:
            await hud.client.ws_connect("/ws", headers=rebound)
        assert err.value.status == 403
        assert hud.store.current.wall_following.max_speed == 4.0
        assert hud.hub.counters.origin_refused >= 3


BAD_VALUES: list[tuple[dict[str, Any], str]] = [
    ({"max_speed": True}, "not true"),
    ({"max_speed": "5"}, "not a string"),
    ({"max_speed": None}, "not null"),
    ({"use_voxel": "yes"}, "valid boolean"),
    ({"use_voxel": 1}, "valid boolean"),
    ({"sor_neighbours": 3.0}, "valid integer"),
    ({"target_method": 1.0}, "numbered choices"),
    ({"driver": ["wf5"]}, "wf5"),
    ({"max_speed\n": 3.0}, "not a parameter name"),
    ({"Max_Speed": 3.0}, "not a parameter name"),
    ({"../etc": 3.0}, "not a parameter name"),
    ({"x" * 300: 3.0}, "not a parameter name"),
]
BAD_BODIES: list[tuple[str, str]] = [
    ('{"max_speed": ' + "9" * 5000 + "}", "more than 20 digits"),
    ('{"max_speed": 1e999}', "too large"),
    ('{"max_speed": NaN}', "not a JSON number"),
    ('{"max_speed": Infinity}', "not a JSON number"),
    ('{"a": ' * 20000 + "1" + "}" * 20000, "larger than"),
    ('{"a": ' * 50 + "1" + "}" * 50, "nested more than"),
    ("[" * 3000 + "]" * 3000, "nested more than"),
    ("[1, 2]", "expected a JSON object"),
    ("{not json", "not valid JSON"),
    ('{"max_speed": 3.0', "not valid JSON"),
]


async def test_strict_input_refused_with_one_line_reasons(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG)
    async with running_hud(tmp_path) as hud:
        for body, why in BAD_VALUES:
            r = await hud.client.post("/api/params", json=body, headers=AUTH)
            assert r.status == 400, body
            assert why in await _reason(r), (body, await _reason(r))
        for text, why in BAD_BODIES:
            r = await hud.client.post("/api/params", data=text, headers=AUTH)
            assert r.status == 400, text[:40]
            assert why in await _reason(r), (text[:40], await _reason(r))
        for name in ("hall%0A", "hall.json", "..", "a" * 41):
            r = await hud.client.post(f"/api/presets/{name}", headers=AUTH)
            assert r.status in (400, 404), name
        async with hud.client.ws_connect("/ws") as ws:
            await authed(ws)
            for text, _ in BAD_BODIES[:4]:
                await ws.send_str(text.replace('{"max_speed"', '{"type": "param", "x"'))
            for body, _ in BAD_VALUES:
                await ws.send_json({"type": "param", "id": 5, "changes": body})
            refused = 0
            while refused < len(BAD_VALUES):
                msg = await ws.receive_json(timeout=3.0)
                assert msg["type"] != "accepted", msg
                refused += msg["type"] == "refused"
                assert "\n" not in msg.get("reason", "")
            assert hud.hub.counters.dropped_messages == 4
        assert hud.store.current == LiveParams()
    assert not (tmp_path / "presets").exists()
    _no_tracebacks(caplog)


async def test_a_slow_body_is_cut_off(tmp_path: Path) -> None:
    async with running_hud(tmp_path, idle_timeout=0.3) as hud:
        reader, writer = await asyncio.open_connection("127.0.0.1", hud.client.port)
        writer.write(
            f"POST /api/params HTTP/1.1\r\nHost: car\r\nAuthorization: Bearer {TOKEN}\r\n"
            "Content-Type: application/json\r\nContent-Length: 100\r\n\r\n{".encode()
        )
        await writer.drain()
        head = await asyncio.wait_for(reader.read(4096), 5.0)
        assert head.startswith(b"HTTP/1.1 408"), head[:60]
        assert b"not received within" in head
        writer.close()
        assert hud.store.current == LiveParams()


async def test_malformed_http_leaves_one_line(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG)
    async with real_site(tmp_path) as (_, port):
        for raw in (
            b"GET / HTTP/1.1\r\nHost: car\r\nBad Header Line\r\n\r\n",
            b"GET / HTTP/1.1\r\nHost: car\r\nX: " + b"y" * 9000 + b"\r\n\r\n",
            b"\x16\x03\x01\x02\x00binary, not http\r\n\r\n",
        ):
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
            writer.write(raw)
            await writer.drain()
            answer = await asyncio.wait_for(reader.read(4096), 5.0)
            assert answer == b"" or answer.split(b" ")[1] == b"400", answer[:40]
            writer.close()
    _no_tracebacks(caplog)


async def test_nothing_is_logged_per_request(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A flood of refused requests must not become a flood of log lines."""
    caplog.set_level(logging.DEBUG)
    async with real_site(tmp_path, http_rate=1000.0) as (_, port), aiohttp.ClientSession() as http:
        for _ in range(50):
            async with http.get(f"http://127.0.0.1:{port}/api/params") as r:
                assert r.status == 401
    assert [r.getMessage() for r in caplog.records if r.levelno >= logging.INFO] == []


async def test_idle_and_slow_header_connections_are_closed(tmp_path: Path) -> None:
    """A connection that sends nothing, and one that sends its header one byte at a time,
    are both closed after idle_timeout."""
    async with real_site(tmp_path, idle_timeout=1.0) as (_, port):
        idle = await asyncio.open_connection("127.0.0.1", port)
        slow = await asyncio.open_connection("127.0.0.1", port)
        loop = asyncio.get_running_loop()
        opened = loop.time()

        async def dribble() -> None:
            for byte in b"GET / HTTP/1.1\r\nHost: car\r\nUser-Agent: " + b"s" * 100:
                slow[1].write(bytes([byte]))
                await asyncio.sleep(0.1)

        dribbler = asyncio.create_task(dribble())
        assert await asyncio.wait_for(idle[0].read(), 5.0) == b""
        assert await asyncio.wait_for(slow[0].read(), 5.0) == b""
        assert loop.time() - opened < 4.0  # well before the header could be complete
        dribbler.cancel()
        for _, writer in (idle, slow):
            writer.close()


async def test_connections_over_the_cap_are_closed_on_arrival(tmp_path: Path) -> None:
    async with real_site(tmp_path, max_connections=3) as (app, port):
        held = [await asyncio.open_connection("127.0.0.1", port) for _ in range(3)]
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        writer.write(b"GET / HTTP/1.1\r\nHost: car\r\n\r\n")
        with contextlib.suppress(ConnectionResetError):
            assert await asyncio.wait_for(reader.read(), 5.0) == b""  # no answer at all
        writer.close()
        assert app[HUB].counters.connections_refused == 1
        r, w = held[0]
        w.write(b"GET / HTTP/1.1\r\nHost: car\r\n\r\n")  # the admitted ones are served
        assert (await asyncio.wait_for(r.readline(), 5.0)).startswith(b"HTTP/1.1 200")
        for _, w in held:
            w.close()


async def test_an_oversized_message_closes_the_socket(tmp_path: Path) -> None:
    async with running_hud(tmp_path) as hud, hud.client.ws_connect("/ws") as ws:
        await authed(ws)
        await ws.send_str('{"type": "ping", "pad": "' + "x" * 20000 + '"}')
        while (msg := await ws.receive(timeout=5.0)).type is aiohttp.WSMsgType.TEXT:
            assert json.loads(msg.data)["type"] != "pong"
        assert msg.type is aiohttp.WSMsgType.CLOSE and msg.data == 1009
