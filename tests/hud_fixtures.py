"""A HUD server on 127.0.0.1 for the web tests, with recording heartbeat sinks."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from aiohttp.test_utils import TestClient, TestServer

from carctl.messages import DriveRequest, Scan
from carctl.params import ParamStore
from carctl.web import HudHub, create_app
from carctl.web.auth import OriginRule, Tokens
from carctl.web.keys import HudLimits, HudSettings

TOKEN = "test-token-0123456789"
SPECTATOR = "spectator-token-0123456789"


@dataclass
class Hud:
    hub: HudHub
    store: ParamStore
    client: TestClient[Any, Any]
    beats: list[tuple[str, float]] = field(default_factory=list)
    releases: list[str] = field(default_factory=list)

    @property
    def base(self) -> str:
        return str(self.client.make_url("/"))


@dataclass
class RecordingSink:
    """The dead-man sink of the tests: keeps every beat and let-go."""

    beat_result: bool = True
    beats: list[tuple[str, float]] = field(default_factory=list)
    releases: list[str] = field(default_factory=list)

    def hold_deadman(self, client: str, now: float) -> bool:
        self.beats.append((client, now))
        return self.beat_result

    def release_deadman(self, client: str) -> None:
        self.releases.append(client)


def settings_for(
    tmp_path: Path,
    *,
    allowed_origins: list[str] | None = None,
    spectator: str = SPECTATOR,
    **limits: Any,
) -> HudSettings:
    return HudSettings(
        tokens=Tokens(TOKEN, spectator),
        presets_dir=tmp_path / "presets",
        origins=OriginRule.of(allowed_origins, frozenset()),
        limits=HudLimits(**limits),
    )


@contextlib.asynccontextmanager
async def running_hud(
    tmp_path: Path,
    *,
    beat_result: bool = True,
    persist_to: Path | None = None,
    settings: HudSettings | None = None,
    **kwargs: Any,
) -> AsyncIterator[Hud]:
    """``beat_result`` is what the heartbeat sink answers (False: another client holds);
    ``kwargs`` go to :func:`settings_for`."""
    hub = HudHub()
    store = ParamStore(persist_to=persist_to or tmp_path / "params.json")
    sink = RecordingSink(beat_result)
    app = create_app(
        hub, store=store, settings=settings or settings_for(tmp_path, **kwargs), drive=sink
    )
    client: TestClient[Any, Any] = TestClient(TestServer(app, host="127.0.0.1"))
    await client.start_server()
    try:
        yield Hud(hub, store, client, sink.beats, sink.releases)
    finally:
        await client.close()


async def authed(ws: Any, token: str = TOKEN) -> dict[str, Any]:
    """Send the token as the first message; returns the server's hello."""
    await ws.send_json({"type": "auth", "token": token})
    hello: dict[str, Any] = await ws.receive_json(timeout=5.0)
    assert hello["type"] == "hello", hello
    return hello


def telemetry_row(i: int) -> dict[str, Any]:
    t = i * 0.02
    return {
        "Datapoint": i,
        "Time": t,
        "Speed": 2.0 + math.sin(t),
        "Maxspeed": 4.0,
        "Acceleration": math.cos(t),
        "AccelerationSmooth": math.cos(t) * 0.8,
        "Angle": 10 * math.sin(t / 2),
        "RPM": 12000.0 + i,
        "Distance": 2.0 * t,
        "DriveMode": "AUTONOMOUS",
        "Safety": "ok",
        "VIn": 12.1,
        "Lap": i // 200,
        "LapTime": 4.0 if i >= 200 else None,
        "Extra": float("nan"),
    }


def fake_scan(stamp: float) -> tuple[Scan, DriveRequest]:
    """A corridor 2.4 m wide that ends 8 m ahead, as the UST-10LX would see it."""
    n = 1081
    angles = -math.radians(135) + math.radians(0.25) * np.arange(n)
    with np.errstate(divide="ignore"):
        side = 1.2 / np.abs(np.sin(angles))
        front = np.where(np.cos(angles) > 0, 8.0 / np.cos(angles), np.inf)
    ranges = np.minimum(side, front)
    ranges[ranges > 30.0] = np.inf
    ranges[::50] = np.inf
    scan = Scan(ranges, -math.radians(135), math.radians(0.25), stamp)
    debug = {
        "left_points": [[x, 1.2] for x in np.linspace(0.2, 6.0, 30).tolist()],
        "right_points": [[x, -1.2] for x in np.linspace(0.2, 6.0, 30).tolist()],
        "left_circle": {"cx": 0.0, "cy": 5.0, "r": 3.8},
        "right_circle": None,
        "curve_entry": [3.0, 0.0],
        "predicted": [1.2, 0.0],
        "target": [1.2, 0.1],
        "curve": "left",
        "limited_by": "max_speed",
        "speed_terms": {"ignored": 1.0},
    }
    return scan, DriveRequest(2.0, 0.1, stamp, 4.0, "max_speed", debug)


async def publish_forever(hub: HudHub, hz: float = 50.0) -> None:
    """The fake runtime: telemetry at ``hz``, a scan every other row."""
    i = 0
    while True:
        hub.publish_telemetry(telemetry_row(i))
        if i % 2 == 0:
            hub.publish_scan(*fake_scan(i * 0.02))
        i += 1
        await asyncio.sleep(1.0 / hz)
