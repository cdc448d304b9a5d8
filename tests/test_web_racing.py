"""The racing layer in the HUD's scan feed: tracked objects with id, box and velocity, the
mode (following at which time gap, passing on which side), plain JSON; drawn by
static/racing.js without a script error."""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path
from typing import Any

import pytest

from carctl.messages import DriveRequest, SpeedLimit
from carctl.pipeline.racing.behaviour import Mode
from carctl.pipeline.racing.layer import RacingView
from carctl.pipeline.racing.opponents import Seen
from carctl.web import HudHub
from carctl.web.racingview import MAX_TRACKS, racing_overlay
from carctl.web.scanview import scan_frame
from tests import scangen as g
from tests.browser import missing
from tests.hud_fixtures import TOKEN, running_hud, telemetry_row

CAR = Seen(3, 2.4, 0.1, 3.5, 0.2, 0.5, 0.3, 0.05, True, 1.2)
BOX = Seen(4, 5.0, -0.4, 0.02, 0.0, 0.3, 0.3, 0.0, False, 2.0)


def _view(mode: Mode = Mode.FOLLOW, gap: float = 2.0, side: int = 0) -> RacingView:
    time_gap = gap / 4.0 if math.isfinite(gap) else math.inf
    return RacingView(mode, side, 0.0, gap, time_gap, 0.6, 3, "", (CAR, BOX))


def _request(view: RacingView) -> DriveRequest:
    return DriveRequest(3.5, 0.0, 0.0, 3.5, SpeedLimit.FOLLOW, {"racing": view})


def test_the_overlay_carries_tracks_mode_and_time_gap() -> None:
    out = scan_frame(g.cast(g.corridor(width=2.0)), _request(_view()), 360)["overlay"]["racing"]
    json.dumps(out, allow_nan=False)
    assert out["mode"] == "follow" and out["leader"] == 3
    assert out["gap"] == 2.0 and out["time_gap"] == 0.5 and out["set_time_gap"] == 0.6
    car, box = out["tracks"]
    assert car == {
        "id": 3, "x": 2.4, "y": 0.1, "vx": 3.5, "vy": 0.2, "length": 0.5, "width": 0.3,
        "yaw": 0.05, "moving": True,
    }  # fmt: skip
    assert box["id"] == 4 and not box["moving"]


def test_unknown_gaps_are_null_and_the_side_is_named() -> None:
    out = racing_overlay(_view(Mode.PASS, gap=math.inf, side=1))
    json.dumps(out, allow_nan=False)
    assert out["gap"] is None and out["time_gap"] is None
    assert out["mode"] == "pass" and out["side"] == "left"


def test_the_tracks_are_bounded_and_nothing_without_the_layer() -> None:
    many = tuple(Seen(k, float(k), 0.0, 1.0, 0.0, 0.5, 0.3, 0.0, True, 1.0) for k in range(20))
    view = RacingView(Mode.CRUISE, 0, 0.0, math.inf, math.inf, 0.5, 0, "", many)
    assert len(racing_overlay(view)["tracks"]) == MAX_TRACKS
    plain = DriveRequest(3.0, 0.0, 0.0, 3.0, SpeedLimit.MAX_SPEED, {})
    assert "racing" not in scan_frame(g.cast(g.corridor(width=2.0)), plain, 360)["overlay"]


async def _racing_feed(hub: HudHub) -> None:
    scan, request = g.cast(g.corridor(width=2.0)), _request(_view())
    i = 0
    while True:
        hub.publish_telemetry(telemetry_row(i))
        hub.publish_scan(scan, request)
        i += 1
        await asyncio.sleep(0.04)


@pytest.mark.skipif(missing() is not None, reason=missing() or "")
async def test_browser_draws_the_racing_view(tmp_path: Path) -> None:
    from tests.browser import open_page

    async with running_hud(tmp_path) as hud:
        feeder = asyncio.create_task(_racing_feed(hud.hub))
        try:
            # open_page fails the test if a script on the page raised (racing.js drawing).
            async with open_page(f"{hud.base}#token={TOKEN}", 390, 844) as page:
                text: Any = None
                for _ in range(250):
                    text = await page.evaluate(
                        "() => { const s = window.carctlHud.scan, r = s && s.overlay.racing;"
                        " return r ? window.carctlRacing.status(r) : null; }"
                    )
                    if text:
                        break
                    await asyncio.sleep(0.02)
                assert text == "racing: following #3: gap 2.0 m, 0.50 s (set 0.60 s)"
        finally:
            feeder.cancel()
