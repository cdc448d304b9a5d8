"""The recognition chain in the HUD's scan feed: voxels with scores, clusters, roles and
obstacles when WF5 runs with use_voxel, thinned on the car; nothing of it without."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from carctl.config import CarConfig
from carctl.messages import DriveRequest, Scan
from carctl.params import LiveParams
from carctl.pipeline import walldetect as W
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.recognition import Recognition
from carctl.pipeline.wf5 import Wf5Driver
from carctl.web import HudHub
from carctl.web.scanview import MAX_VOXELS, ROLE_NAMES, recognition, scan_frame
from tests import scangen as g
from tests.browser import missing
from tests.hud_fixtures import TOKEN, authed, running_hud, telemetry_row


def _params(use_voxel: bool) -> LiveParams:
    base = LiveParams()
    wf = base.wall_following.model_copy(update={"use_voxel": use_voxel})
    return base.model_copy(update={"wall_following": wf})


def _scene() -> Scan:
    """A 2 m corridor with a 0.3 × 0.35 m box 3 m ahead, left of the centre line."""
    box = g.polyline([(3.0, 0.1), (3.3, 0.1), (3.3, 0.45), (3.0, 0.45), (3.0, 0.1)])
    return g.cast(np.vstack([g.corridor(width=2.0), box]), noise=0.01)


def _request(use_voxel: bool) -> tuple[Scan, DriveRequest]:
    scan = _scene()
    return scan, Wf5Driver(CarConfig()).step(scan, _params(use_voxel), VehicleEstimate(speed=3.0))


def test_role_names_follow_walldetect() -> None:
    roles = {
        W.ROLE_NOISE: "noise", W.ROLE_LEFT: "left", W.ROLE_RIGHT: "right",
        W.ROLE_OBSTACLE: "obstacle", W.ROLE_ON_WALL: "on_wall",
        W.ROLE_WALL_PIECE: "wall_piece", W.ROLE_OUTSIDE: "outside",
    }  # fmt: skip
    assert all(ROLE_NAMES[value] == name for value, name in roles.items())
    assert len(ROLE_NAMES) == len(roles)


def test_scan_frame_carries_the_recognition_with_use_voxel() -> None:
    scan, request = _request(True)
    rec = request.debug["recognition"]
    assert isinstance(rec, Recognition)
    out = scan_frame(scan, request, 360)["overlay"]["recognition"]
    json.dumps(out, allow_nan=False)  # plain JSON, no numpy left
    assert out["voxel_size"] == 0.15 and out["voxel_count"] == rec.voxels.n
    assert len(out["voxels"]) == rec.voxels.n <= MAX_VOXELS  # few enough: all sent
    assert out["clusters"] == rec.clusters.n_clusters >= 3  # two walls and the box
    assert all(len(v) == 5 and 0.0 < v[2] <= 1.0 for v in out["voxels"])
    roles = {ROLE_NAMES[v[4]] for v in out["voxels"]}
    assert {"left", "right", "obstacle"} <= roles
    for x, y, _score, _cluster, role in out["voxels"]:
        if ROLE_NAMES[role] == "left":
            assert abs(y - 1.0) < 0.15
        if ROLE_NAMES[role] == "obstacle":
            assert 2.8 < x < 3.5 and 0.0 < y < 0.5
    (box,) = out["obstacles"]
    assert 2.8 < box["cx"] < 3.4 and 0.1 < box["cy"] < 0.4
    assert box["x_min"] < box["cx"] < box["x_max"] and box["y_min"] < box["cy"] < box["y_max"]
    assert out["roles"] == list(ROLE_NAMES)


def test_no_recognition_without_use_voxel() -> None:
    scan, request = _request(False)
    assert "recognition" not in request.debug
    assert "recognition" not in scan_frame(scan, request, 360)["overlay"]


def test_voxels_are_thinned_on_the_car() -> None:
    _, request = _request(True)
    rec = request.debug["recognition"]
    assert isinstance(rec, Recognition)
    out = recognition(rec, max_voxels=20)
    assert 10 <= len(out["voxels"]) <= 20 and out["voxel_count"] == rec.voxels.n
    assert out["obstacles"]  # the boxes are never thinned away


async def _recognition_feed(hub: HudHub) -> None:
    scan, request = _request(True)
    i = 0
    while True:
        hub.publish_telemetry(telemetry_row(i))
        hub.publish_scan(scan, request)
        i += 1
        await asyncio.sleep(0.04)


async def test_websocket_scan_feed_contains_the_recognition(tmp_path: Path) -> None:
    async with running_hud(tmp_path) as hud:
        feeder = asyncio.create_task(_recognition_feed(hud.hub))
        try:
            async with hud.client.ws_connect("/ws") as ws:
                await authed(ws)
                msg: dict[str, Any] = {}
                async with asyncio.timeout(3.0):
                    while msg.get("type") != "scan":
                        msg = await ws.receive_json()
                rec = msg["overlay"]["recognition"]
                assert rec["obstacles"] and rec["voxels"]
                assert len(rec["voxels"]) <= MAX_VOXELS
        finally:
            feeder.cancel()


@pytest.mark.skipif(missing() is not None, reason=missing() or "")
async def test_browser_shows_the_voxel_legend_and_toggles_it(tmp_path: Path) -> None:
    from tests.browser import open_page

    async with running_hud(tmp_path) as hud:
        feeder = asyncio.create_task(_recognition_feed(hud.hub))
        try:
            async with open_page(f"{hud.base}#token={TOKEN}", 390, 844) as page:
                await page.wait_for_selector("#rec-legend:not([hidden])")
                await page.select_option("#scan-voxels", "cluster")
                assert await page.is_visible("#rec-legend")
                await page.select_option("#scan-voxels", "off")
                await page.wait_for_selector("#rec-legend[hidden]", state="attached")
        finally:
            feeder.cancel()
