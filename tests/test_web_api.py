"""The HUD server over real loopback HTTP and websockets (aiohttp's test client)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any, get_args

import aiohttp
import pytest

from carctl.params import DriverName
from carctl.web import HudHub
from carctl.web.scanview import scan_frame
from tests.hud_fixtures import (
    TOKEN,
    authed,
    fake_scan,
    publish_forever,
    running_hud,
    telemetry_row,
)

AUTH = {"Authorization": f"Bearer {TOKEN}"}


async def _next(ws: aiohttp.ClientWebSocketResponse, kind: str) -> Any:
    async with asyncio.timeout(3.0):
        while True:
            msg = await ws.receive_json()
            if msg["type"] == kind:
                return msg


async def test_schema_and_values(tmp_path: Path) -> None:
    async with running_hud(tmp_path) as hud:
        schema = await (await hud.client.get("/api/params/schema", headers=AUTH)).json()
        by_name = {f"{p['group']}.{p['name']}": p for p in schema}
        ms = by_name["wall_following.max_speed"]
        assert (ms["type"], ms["min"], ms["max"], ms["unit"]) == ("float", 0.0, 20.0, "m/s")
        assert by_name["general.driver"]["choices"] == list(get_args(DriverName))
        assert by_name["general.driver"]["choices"][:3] == ["wf5", "wf2", "disparity"]
        values = await (await hud.client.get("/api/params", headers=AUTH)).json()
        assert values["wall_following.max_speed"] == hud.store.current.wall_following.max_speed
        page = await hud.client.get("/")
        assert page.status == 200 and "hud.js" in await page.text()
        assert "default-src 'self'" in page.headers["Content-Security-Policy"]
        for path in ("/static/hud.js", "/static/vendor/uplot/uPlot.iife.min.js"):
            assert (await hud.client.get(path)).status == 200


async def test_valid_change_applies_and_persists(tmp_path: Path) -> None:
    async with running_hud(tmp_path) as hud:
        r = await hud.client.post("/api/params", json={"max_speed": 3.5}, headers=AUTH)
        assert r.status == 200
        assert (await r.json())["accepted"] == {"wall_following.max_speed": 3.5}
        assert hud.store.current.wall_following.max_speed == 3.5
        saved = json.loads((tmp_path / "params.json").read_text())
        assert saved["wall_following"]["max_speed"] == 3.5


async def test_invalid_change_applies_nothing(tmp_path: Path) -> None:
    async with running_hud(tmp_path) as hud:
        before = hud.store.current
        body = {"max_speed": 3.0, "pid_p": 99.0}  # the second is out of range
        r = await hud.client.post("/api/params", json=body, headers=AUTH)
        assert r.status == 400
        reason = (await r.json())["reason"]
        assert "pid_p" in reason and "10" in reason
        assert hud.store.current == before
        r = await hud.client.post("/api/params", data="{not json", headers=AUTH)
        assert r.status == 400
        r = await hud.client.post("/api/params", json={"no_such": 1}, headers=AUTH)
        assert r.status == 400 and "unknown parameter" in (await r.json())["reason"]
        assert hud.store.current == before


async def test_unsaved_change_applies_nothing(tmp_path: Path) -> None:
    (tmp_path / "blocker").write_text("a file where the parameter folder should be")
    async with running_hud(tmp_path, persist_to=tmp_path / "blocker" / "params.json") as hud:
        before = hud.store.current
        r = await hud.client.post("/api/params", json={"max_speed": 3.0}, headers=AUTH)
        assert r.status == 500 and "nothing applied" in (await r.json())["reason"]
        async with hud.client.ws_connect("/ws") as ws:
            await authed(ws)
            await ws.send_json({"type": "param", "changes": {"max_speed": 3.0}})
            assert "nothing applied" in (await _next(ws, "refused"))["reason"]
        assert hud.store.current == before


async def test_token_refused(tmp_path: Path) -> None:
    async with running_hud(tmp_path) as hud:
        before = hud.store.current
        r = await hud.client.post("/api/params", json={"max_speed": 3.0})
        assert r.status == 401
        bad = {"Authorization": "Bearer wrong"}
        r = await hud.client.post("/api/params", json={"max_speed": 3.0}, headers=bad)
        assert r.status == 403
        assert (await hud.client.post("/api/presets/a", headers=bad)).status == 403
        assert (await hud.client.post("/api/params/reset", json={}, headers=bad)).status == 403
        assert hud.store.current == before
        for first in (
            {"type": "param", "token": "wrong", "changes": {"max_speed": 3.0}},
            {"type": "deadman", "held": True},
        ):
            async with hud.client.ws_connect("/ws") as ws:
                await ws.send_json(first)
                msg = await ws.receive(timeout=3.0)  # nothing but the close
                assert msg.type is aiohttp.WSMsgType.CLOSE and msg.data == 4001
                assert "token" in msg.extra
        assert hud.store.current == before
        assert hud.beats == []


async def test_origin_refused(tmp_path: Path) -> None:
    async with running_hud(tmp_path) as hud:
        with pytest.raises(aiohttp.WSServerHandshakeError) as err:
            await hud.client.ws_connect("/ws", origin="http://evil.example")
        assert err.value.status == 403
        same = str(hud.client.make_url("")).rstrip("/")
        async with hud.client.ws_connect("/ws", origin=same) as ws:
            await authed(ws)
        r = await hud.client.post(
            "/api/params",
            json={"max_speed": 3.0},
            headers={**AUTH, "Origin": "http://evil.example"},
        )
        assert r.status == 403


async def test_allowed_origins_list(tmp_path: Path) -> None:
    async with running_hud(tmp_path, allowed_origins=["https://car.local:8443"]) as hud:
        async with hud.client.ws_connect("/ws", origin="https://car.local:8443") as ws:
            await authed(ws)
        with pytest.raises(aiohttp.WSServerHandshakeError):
            await hud.client.ws_connect("/ws", origin=str(hud.client.make_url("")).rstrip("/"))


async def test_malformed_messages_dropped_and_counted(tmp_path: Path) -> None:
    async with running_hud(tmp_path) as hud:
        bad: list[str | bytes] = [
            "not json",
            "[1, 2]",
            '{"no": "type"}',
            '{"type": 5}',
            '{"type": "launch_missiles"}',
            json.dumps({"type": "deadman", "held": "yes"}),
            json.dumps({"type": "param", "changes": []}),
            json.dumps({"type": "reset", "names": [1]}),
            "[" * 5000,
            '{"type": "ping", "id": ' + "9" * 5000 + "}",
            '{"type": "ping", "id": NaN}',
            '{"type": "param", "changes": {"max_speed": 1e999}}',
            b"\x00\x01binary",
        ]
        async with hud.client.ws_connect("/ws") as ws:
            await authed(ws)
            for msg in bad:
                await (ws.send_bytes(msg) if isinstance(msg, bytes) else ws.send_str(msg))
            await ws.send_json({"type": "ping", "id": 7})
            assert (await _next(ws, "pong"))["id"] == 7  # the socket survived all of it
        assert hud.hub.counters.dropped_messages == len(bad)
        stats = await (await hud.client.get("/api/stats", headers=AUTH)).json()
        assert stats["dropped_messages"] == len(bad)
        assert hud.store.current == type(hud.store.current)()


async def test_ws_param_change_is_echoed_to_every_client(tmp_path: Path) -> None:
    async with (
        running_hud(tmp_path) as hud,
        hud.client.ws_connect("/ws") as a,
        hud.client.ws_connect("/ws") as b,
    ):
        await authed(a)
        await authed(b)
        await _next(a, "params")
        await _next(b, "params")
        change = {"type": "param", "id": 1, "changes": {"max_speed": 4.25}}
        await a.send_json(change)
        assert (await _next(a, "accepted"))["values"] == {"wall_following.max_speed": 4.25}
        for ws in (a, b):
            echo = await _next(ws, "params")
            assert echo["values"]["wall_following.max_speed"] == 4.25
            assert echo["changed"] == {"wall_following.max_speed": 4.25}
        # A change made elsewhere (the command line, a preset) reaches the clients too.
        hud.store.set("pid_p", 2.0)
        assert (await _next(b, "params"))["changed"] == {"wall_following.pid_p": 2.0}
        await a.send_json({"type": "param", "id": 2, "changes": {"pid_p": -1}})
        refused = await _next(a, "refused")
        assert refused["id"] == 2 and "pid_p" in refused["reason"]
        assert hud.store.current.wall_following.pid_p == 2.0
        await a.send_json({"type": "reset", "names": ["wall_following"]})
        echo = await _next(b, "params")
        assert echo["values"]["wall_following.max_speed"] == 9.0


async def test_telemetry_at_20hz_to_three_clients(tmp_path: Path) -> None:
    async with running_hud(tmp_path) as hud:
        sockets = [await hud.client.ws_connect("/ws") for _ in range(3)]
        for ws in sockets:
            await authed(ws)
        publisher = asyncio.create_task(publish_forever(hud.hub, hz=50.0))
        try:
            await asyncio.sleep(0.2)
            loop = asyncio.get_running_loop()

            async def count(ws: aiohttp.ClientWebSocketResponse) -> tuple[int, int]:
                telemetry = scans = 0
                end = loop.time() + 1.5
                while (left := end - loop.time()) > 0:
                    try:
                        msg = await ws.receive_json(timeout=left)
                    except TimeoutError:
                        break
                    telemetry += msg["type"] == "telemetry"
                    scans += msg["type"] == "scan"
                return telemetry, scans

            published = hud.hub.counters.telemetry_published
            results = await asyncio.gather(*(count(ws) for ws in sockets))
            published = hud.hub.counters.telemetry_published - published
        finally:
            publisher.cancel()
            for ws in sockets:
                await ws.close()
        # >= 20 Hz of the 50 Hz published; a machine too loaded to publish 50 Hz (the fake
        # runtime's own sleeps) gets its rows forwarded all the same, up to the 30 Hz cap.
        for telemetry, scans in results:
            assert telemetry >= min(20.0 * 1.5, 0.6 * published), (results, published)
            assert telemetry / 1.5 <= 35.0, results  # the 30 Hz cap holds
            assert scans / 1.5 >= 8.0, results
        assert hud.hub.counters.frames_skipped > 0  # 50 Hz published, 30 Hz sent: newest wins


async def test_telemetry_message_content(tmp_path: Path) -> None:
    async with running_hud(tmp_path) as hud, hud.client.ws_connect("/ws") as ws:
        await authed(ws)
        for i in range(0, 420, 10):
            hud.hub.publish_telemetry(telemetry_row(i))
        msg = await _next(ws, "telemetry")
        assert msg["row"]["Datapoint"] == 410  # only the newest, no backlog
        assert msg["row"]["Extra"] is None  # NaN is not JSON
        assert msg["laps"] == {"count": 2, "last": 4.0, "best": 4.0, "avg": 4.0}
        assert "events" not in msg  # events come in messages of their own
        hud.hub.publish_scan(*fake_scan(1.0))
        scan = await _next(ws, "scan")
        assert 0 < len(scan["points"]) <= hud.hub.scan_points
        assert scan["overlay"]["left_circle"] == {"cx": 0.0, "cy": 5.0, "r": 3.8}
        assert scan["overlay"]["target"] == [1.2, 0.1]
        assert "speed_terms" not in scan["overlay"]


def test_scan_thinning() -> None:
    scan, request = fake_scan(0.0)
    frame = scan_frame(scan, request, max_points=100)
    assert 50 <= len(frame["points"]) <= 100
    # Every point kept lies on a wall of the corridor (|y| = 1.2 or x = 8), none invented.
    assert all(abs(abs(y) - 1.2) < 0.01 or abs(x - 8.0) < 0.01 for x, y in frame["points"])
    assert frame["overlay"]["right_circle"] is None
    assert scan_frame(scan, None, 100)["overlay"] == {}


async def test_heartbeats_forwarded_and_released(tmp_path: Path) -> None:
    async with running_hud(tmp_path) as hud:
        async with hud.client.ws_connect("/ws") as ws:
            client = (await authed(ws))["client"]
            for _ in range(3):
                await ws.send_json({"type": "deadman", "held": True})
            await ws.send_json({"type": "deadman", "held": False})
            await ws.send_json({"type": "ping"})
            await _next(ws, "pong")
            assert [c for c, _ in hud.beats] == [client] * 3
            assert hud.beats[0][1] <= hud.beats[2][1]
            assert hud.releases == [client]
        async with asyncio.timeout(3.0):  # closing the socket releases too
            while len(hud.releases) < 2:  # noqa: ASYNC110 - the sink has no event to wait on
                await asyncio.sleep(0.01)
        assert hud.releases == [client, client]


async def test_refused_heartbeat_is_reported(tmp_path: Path) -> None:
    async with (
        running_hud(tmp_path, beat_result=False) as hud,
        hud.client.ws_connect("/ws") as ws,
    ):
        await authed(ws)
        await ws.send_json({"type": "deadman", "held": True})
        assert "another client" in (await _next(ws, "refused"))["reason"]


async def test_presets_round_trip(tmp_path: Path) -> None:
    async with running_hud(tmp_path) as hud:
        c = hud.client
        await c.post("/api/params", json={"max_speed": 5.5, "driver": "wf2"}, headers=AUTH)
        assert (await c.post("/api/presets/hall-1", headers=AUTH)).status == 200
        assert await (await c.get("/api/presets", headers=AUTH)).json() == ["hall-1"]
        saved = json.loads((tmp_path / "presets" / "hall-1.json").read_text())
        assert saved == {"general": {"driver": "wf2"}, "wall_following": {"max_speed": 5.5}}
        await c.post("/api/params/reset", json={}, headers=AUTH)
        assert hud.store.current.wall_following.max_speed == 9.0
        assert (await c.post("/api/presets/hall-1/load", headers=AUTH)).status == 200
        assert hud.store.current.wall_following.max_speed == 5.5
        assert hud.store.current.general.driver == "wf2"
        assert (await c.post("/api/presets/missing/load", headers=AUTH)).status == 404
        assert (await c.post("/api/presets/..%2Fescape", headers=AUTH)).status in (400, 404)
        assert (await c.post("/api/presets/bad name!", headers=AUTH)).status == 400
        assert (await c.post("/api/presets/x/load")).status == 401
        assert not list((tmp_path / "presets").glob(".*.tmp"))


async def test_shutdown_closes_clients_and_lets_go_of_a_held_dead_man(tmp_path: Path) -> None:
    async with running_hud(tmp_path) as hud:
        ws = await hud.client.ws_connect("/ws")
        client = (await authed(ws))["client"]
        await ws.send_json({"type": "deadman", "token": TOKEN, "held": True})
        await ws.send_json({"type": "ping"})
        await _next(ws, "pong")  # handled in order: the hold arrived before the pong
        assert [c for c, _ in hud.beats] == [client]
        assert hud.releases == []  # held while the server runs
    msg = await ws.receive(timeout=3.0)
    assert msg.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED)
    assert hud.hub.counters.clients == 0
    assert hud.releases == [client]  # the server's stop let go of the held dead-man


def test_hub_keeps_only_the_newest() -> None:
    hub = HudHub()
    for i in range(1000):
        hub.publish_telemetry(telemetry_row(i))
    msg = hub.telemetry_message()
    assert msg is not None and msg["row"]["Datapoint"] == 999 and msg["seq"] == 1000
    assert len(hub.events) == 0  # rows are not events
