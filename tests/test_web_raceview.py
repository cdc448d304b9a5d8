"""The HUD's race view: the map message, the lap table, what reaches a client and when,
and the panel in Chromium during a race run of the fast simulator."""

from __future__ import annotations

import asyncio
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from carctl.config import Config
from carctl.messages import DriveRequest, Scan
from carctl.params import ParamStore
from carctl.safety.events import SafetyEvent
from carctl.telemetry import TelemetryFrame
from carctl.telemetry.stats import TelemetryStats
from carctl.web.feed import feed
from carctl.web.raceview import (
    MAX_LINE_POINTS,
    MAX_WALL_POINTS,
    RaceLapTable,
    race_cells,
    race_map_message,
)
from tests.browser import missing, open_page
from tests.hud_fixtures import TOKEN, authed, running_hud

PHASES = ("mapping", "planning", "lost", "racing")


@dataclass
class FakeMap:
    points: np.ndarray

    def wall_points(self) -> np.ndarray:
        return self.points


@dataclass
class FakeLine:
    path: np.ndarray
    v: np.ndarray


def circle(n: int, r: float) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    return np.column_stack((r * np.cos(a), r * np.sin(a)))


def test_the_map_message_is_bounded_and_in_centimetres() -> None:
    walls = FakeMap(circle(20000, 5.0))
    line = FakeLine(circle(9000, 4.0), np.linspace(1.0, 6.0, 9000))
    msg = race_map_message(walls, line)
    assert msg["type"] == "racemap"
    assert 0 < len(msg["walls"]) <= MAX_WALL_POINTS
    assert 0 < len(msg["line"]) <= MAX_LINE_POINTS
    assert msg["walls"][0] == [500, 0] and msg["line"][0] == [400, 0, 100]
    assert msg["v_max"] == 6.0
    assert race_map_message(None, None) == {
        "type": "racemap",
        "walls": [],
        "line": [],
        "v_max": 0.0,
    }


def test_race_cells_come_from_the_race_debug_only() -> None:
    race = {"phase": "racing", "pose": [1.0, 2.0, 0.5], "inliers": 0.9, "lateral_error": -0.04}
    cells = race_cells(race)
    assert cells == {
        "Race.phase": "racing",
        "Race.x": 1.0,
        "Race.y": 2.0,
        "Race.yaw": 0.5,
        "Race.inliers": 0.9,
        "Race.lateral_error": -0.04,
    }
    assert race_cells({}) == {}
    assert "Race.x" not in race_cells({"phase": "mapping", "pose": "bad", "nodes": 12})


def scan_with_nearest(r: float) -> Scan:
    ranges = np.full(1081, 5.0)
    ranges[100] = r
    return Scan(ranges, -2.35, 0.0044, 0.0)


def test_the_lap_table_has_time_delta_wall_and_lateral_error() -> None:
    table = RaceLapTable()
    mapping = {"phase": "mapping"}
    table.update({"Lap": 0}, mapping, scan_with_nearest(0.6))
    table.update({"Lap": 0}, mapping, scan_with_nearest(0.4))
    table.update({"Lap": 1, "LapTime": 30.0}, {"phase": "racing", "lateral_error": 0.1}, None)
    table.update({"Lap": 1}, {"phase": "racing", "lateral_error": -0.3}, scan_with_nearest(0.5))
    table.update({"Lap": 2, "LapTime": 20.0}, {"phase": "racing", "lateral_error": 0.0}, None)
    first, second = table.laps
    assert first == {
        "lap": 1,
        "time": 30.0,
        "min_wall": 0.4,
        "max_error": None,  # the mapping lap follows no raceline
        "mean_error": None,
        "delta": 10.0,
    }
    assert second["min_wall"] == 0.5 and second["delta"] == 0.0
    assert second["max_error"] == 0.3 and second["mean_error"] == pytest.approx(0.2)
    version = table.version
    table.update({"Lap": 0}, mapping, None)  # a new run
    assert table.laps == [] and table.version > version


async def test_the_map_goes_only_to_authenticated_clients_once_per_change(
    tmp_path: Path,
) -> None:
    async with running_hud(tmp_path) as hud:
        line = FakeLine(circle(400, 4.0), np.full(400, 3.0))
        hud.hub.publish_race_plan(FakeMap(circle(800, 5.0)), line)
        async with hud.client.ws_connect("/ws") as ws:
            # Nothing before the token: a stranger gets no map, only the close.
            await ws.send_json({"type": "params"})
            closed = await ws.receive(timeout=5.0)
            assert closed.type.name in ("CLOSE", "CLOSED", "CLOSING")
        async with hud.client.ws_connect("/ws") as ws:
            await authed(ws)
            maps = await collect(ws, "racemap", 1.0)
            assert len(maps) == 1 and len(maps[0]["line"]) == 400
            for _ in range(5):  # the same plan again: never resent
                hud.hub.publish_telemetry({"Time": 0.0})
                await asyncio.sleep(0.02)
            assert await collect(ws, "racemap", 0.5) == []
            hud.hub.publish_race_plan(FakeMap(circle(800, 6.0)), line)
            hud.hub.publish_race_plan(FakeMap(circle(800, 7.0)), line)
            # A burst of changes: within the per-client interval only the newest goes out.
            later = await collect(ws, "racemap", 2.5)
            assert 1 <= len(later) <= 2 and later[-1]["walls"][0] == [700, 0]


async def collect(ws: Any, kind: str, seconds: float) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    loop = asyncio.get_running_loop()
    end = loop.time() + seconds
    while (left := end - loop.time()) > 0:
        try:
            msg = await ws.receive_json(timeout=left)
        except TimeoutError:
            break
        if msg.get("type") == kind:
            out.append(msg)
    return out


class FastCar:
    """The CarView of a fast-mode stack, for the browser test: the HUD reads it as it
    reads the car (the real feed task, the real hub)."""

    def __init__(self, stack: Any) -> None:
        self.stack = stack

    @property
    def driver(self) -> object:
        return self.stack.core.driver

    def telemetry_frame(self) -> TelemetryFrame:
        frame: TelemetryFrame = self.stack.frame_now()
        return frame

    def safety_filters(self) -> Mapping[str, str]:
        return {}

    def latest_scan(self) -> Scan | None:
        scan: Scan | None = self.stack.pilot.lidar.latest
        return scan

    def latest_request(self) -> DriveRequest | None:
        request: DriveRequest | None = self.stack.core.request
        return request

    def record_switch(self) -> None:
        return None

    def safety_events(self) -> Sequence[SafetyEvent]:
        events: Sequence[SafetyEvent] = self.stack.core.events
        return events

    def hold_deadman(self, client: str, now: float) -> bool:
        return False

    def release_deadman(self, client: str) -> None:
        return None

    def grip(self) -> Mapping[str, float | bool | None]:
        r = self.stack.core.grip_reading
        if r is None:
            return {"estimate": None, "used": None, "adapting": False}
        return {"estimate": r.estimate, "used": r.used, "adapting": r.adapting}


async def drive(session: Any, stop: asyncio.Event) -> None:
    """Step the fast simulator, yielding to the loop every simulated 20 ms."""
    while not session.done and not stop.is_set():
        t0 = session.world.time
        while session.world.time - t0 < 0.02 and not session.done:
            session.step()
        await asyncio.sleep(0)


@pytest.mark.skipif(missing() is not None, reason=missing() or "")
@pytest.mark.timeout(600)
async def test_the_race_view_draws_and_the_lap_table_fills_during_a_race(tmp_path: Path) -> None:
    from carctl.sim.track import load_track
    from carctl.sim.world import World
    from carctl.stack.fast import FastStack

    config = Config()
    store = ParamStore()
    store.set("general.driver", "race")
    stack = FastStack(World(load_track("seed"), config, seed=0), config, store)
    session = stack.session(3, track_name="seed")
    stop = asyncio.Event()
    async with running_hud(tmp_path) as hud:
        car = FastCar(stack)
        feeder = asyncio.create_task(feed(hud.hub, car, TelemetryStats.for_config(config), 0.04))
        sim = asyncio.create_task(drive(session, stop))
        try:
            async with open_page(f"{hud.base}#token={TOKEN}", 390, 844) as page:
                await page.wait_for_selector("#conn.ok")
                section = page.locator("#raceview")
                await wait_attr(page, "#raceview", "phase", lambda v: v in PHASES, 60)
                await wait_attr(page, "#raceview", "laps", lambda v: int(v) >= 1, 240)
                await wait_attr(page, "#raceview", "walls", lambda v: int(v) > 100, 120)
                assert int(await section.get_attribute("data-line") or 0) > 100
                await wait_attr(page, "#raceview", "drawn", lambda v: int(v) > 0, 30)
                await wait_attr(page, "#raceview", "pose", lambda v: v == "1", 60)
                # The last drawing drew every raceline segment and wall point it was sent.
                assert await section.get_attribute(
                    "data-drawn-line"
                ) == await section.get_attribute("data-line")
                await wait_attr(page, "#raceview", "laps", lambda v: int(v) >= 2, 300)
                rows = page.locator("#race-laps tbody tr")
                table = [
                    [await c.inner_text() for c in await row.locator("td").all()]
                    for row in await rows.all()
                ]
                by_lap = {int(r[0]): r for r in table}
                mapping, racing = by_lap[1], by_lap[2]
                assert mapping[4] == "—"  # the mapping lap follows no raceline
                assert float(racing[1]) < float(mapping[1])  # racing beats the mapping lap
                assert racing[2] == "best" or racing[2].startswith("+")
                assert 0.0 <= float(racing[5]) <= float(racing[4]) < 50.0  # cm off the line
                assert all(float(r[3]) > 0.1 for r in table)  # min wall distance, clean laps
                shot = os.environ.get("CARCTL_RACEVIEW_SHOT")  # docs/hud-raceview-phone.png
                if shot:
                    await section.screenshot(path=shot)
        finally:
            stop.set()
            feeder.cancel()
            await asyncio.gather(sim, feeder, return_exceptions=True)
            stack.close()
    assert stack.world.crash is None


async def wait_attr(page: Any, selector: str, name: str, ok: Any, seconds: float) -> None:
    """Poll a ``data-`` attribute from Python (the HUD's CSP allows no eval in the page)."""
    loop = asyncio.get_running_loop()
    end = loop.time() + seconds
    value = None
    while loop.time() < end:
        value = await page.locator(selector).get_attribute(f"data-{name}")
        if value is not None and ok(value):
            return
        await asyncio.sleep(0.2)
    raise AssertionError(f"{selector} data-{name} is {value!r} after {seconds} s")
