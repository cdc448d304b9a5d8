"""Safety events from the car to the page: the feed publishes each new one once, every
client gets them (late ones too), and the page lists the newest, bounded."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import aiohttp
import pytest
from aiohttp.test_utils import TestClient, TestServer

from carctl.messages import DriveRequest, Scan
from carctl.params import ParamStore
from carctl.safety.events import SafetyEvent, SafetyEventKind, SafetyEventLog
from carctl.telemetry import TelemetryFrame
from carctl.telemetry.stats import TelemetryStats
from carctl.web import HudHub, create_app
from carctl.web.car_view import RecordSwitch
from carctl.web.feed import MAX_EVENTS_PER_TURN, EventRelay, feed
from tests.browser import missing
from tests.hud_fixtures import TOKEN, authed, fake_scan, settings_for


@dataclass
class FakeCar:
    """A car as the HUD reads it, with a safety log the test appends to."""

    time: float = 100.0
    events: SafetyEventLog = field(default_factory=SafetyEventLog)
    beats: list[str] = field(default_factory=list)

    def telemetry_frame(self) -> TelemetryFrame:
        self.time += 0.04
        return TelemetryFrame(self.time, 1.0, 2.0, 0.0, 3000.0, "LOCKED", "ready")

    def safety_filters(self) -> Mapping[str, str]:
        return {"deadman": "released (none)", "latch": "clear"}

    def latest_scan(self) -> Scan | None:
        return fake_scan(self.time)[0]

    def latest_request(self) -> DriveRequest | None:
        return None

    def hold_deadman(self, client: str, now: float) -> bool:
        self.beats.append(client)
        return True

    def release_deadman(self, client: str) -> None:
        pass

    def record_switch(self) -> RecordSwitch | None:
        return None

    def safety_events(self) -> Sequence[SafetyEvent]:
        return self.events

    def add(self, kind: SafetyEventKind, reason: str) -> None:
        self.events.append(SafetyEvent(self.time, kind, reason))


@contextlib.asynccontextmanager
async def fed_hud(
    tmp_path: Path, car: FakeCar
) -> AsyncIterator[tuple[HudHub, TestClient[Any, Any]]]:
    hub = HudHub()
    app = create_app(hub, store=ParamStore(), settings=settings_for(tmp_path), drive=car)
    client: TestClient[Any, Any] = TestClient(TestServer(app, host="127.0.0.1"))
    await client.start_server()
    feeder = asyncio.create_task(feed(hub, car, TelemetryStats(), 0.02))
    try:
        yield hub, client
    finally:
        feeder.cancel()
        await client.close()


async def _events(ws: aiohttp.ClientWebSocketResponse, count: int) -> list[dict[str, Any]]:
    """The events list once it holds ``count`` entries."""
    async with asyncio.timeout(5.0):
        while True:
            msg = await ws.receive_json()
            if msg["type"] == "events" and len(msg["events"]) >= count:
                return list(msg["events"])


async def test_new_events_reach_every_client_once(tmp_path: Path) -> None:
    car = FakeCar()
    car.add(SafetyEventKind.FAULT, "LiDAR scan stale (0.15 s)")  # before anyone watches
    async with fed_hud(tmp_path, car) as (hub, client), client.ws_connect("/ws") as ws:
        await authed(ws)
        first = await _events(ws, 1)
        assert first == [
            {"time": pytest.approx(0.0, abs=0.05), "kind": "fault", "reason": first[0]["reason"]}
        ]
        car.add(SafetyEventKind.ESTOP, "STOP (object 0.62 m)")
        car.add(SafetyEventKind.DEADMAN_LOST, "HUD hold-to-drive of hud-1 silent for 0.21 s")
        events = await _events(ws, 3)
        assert [e["kind"] for e in events] == ["fault", "estop", "deadman_lost"]
        assert events[1]["reason"] == "STOP (object 0.62 m)"
        assert events[2]["time"] > events[0]["time"]  # on the telemetry's time axis
        # A client that connects now sees the same list, and nothing was published twice.
        async with client.ws_connect("/ws") as late:
            await authed(late)
            assert await _events(late, 3) == events
        assert hub.counters.events_published == 3


def test_a_burst_is_relayed_in_bounded_turns() -> None:
    car = FakeCar()
    hub = HudHub()
    relay = EventRelay(hub, car)
    relay.origin = car.time
    for i in range(3 * MAX_EVENTS_PER_TURN + 5):
        car.add(SafetyEventKind.FAULT, f"fault {i}")
    turns = []
    while n := relay.relay():
        turns.append(n)
    assert turns == [MAX_EVENTS_PER_TURN] * 3 + [5]
    assert hub.counters.events_published == 3 * MAX_EVENTS_PER_TURN + 5
    assert len(hub.events) == 20  # the hub keeps the newest
    assert hub.events[-1]["reason"] == f"fault {3 * MAX_EVENTS_PER_TURN + 4}"
    assert relay.relay() == 0  # nothing new: nothing published


@pytest.mark.skipif(missing() is not None, reason=missing() or "")
async def test_the_page_lists_the_newest_events(tmp_path: Path) -> None:
    from tests.browser import open_page

    car = FakeCar()
    async with (
        fed_hud(tmp_path, car) as (_, client),
        open_page(f"{client.make_url('/')}#token={TOKEN}") as page,
    ):
        await page.wait_for_selector("#conn.ok")
        for i in range(25):
            kind = SafetyEventKind.BATTERY_CUTOFF if i == 24 else SafetyEventKind.FAULT
            car.add(kind, f"event {i}")
        await page.wait_for_selector("#event-list li:text('event 24')")
        items = await page.locator("#event-list li").all_text_contents()
        assert len(items) == 20  # bounded
        assert "battery cut-off: event 24" in items[0]  # newest first, named
        assert "fault: event 5" in items[-1]
        assert await page.locator("#event-list li.ev-battery_cutoff").count() == 1
