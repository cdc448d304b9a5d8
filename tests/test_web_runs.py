"""The HUD's runs API on 127.0.0.1: list, download and report need the token; the record
switch starts and stops a recording."""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest
from aiohttp.test_utils import TestClient, TestServer

from carctl.config import Config
from carctl.params import ParamStore
from carctl.record import read_recording
from carctl.record.recorder import RunRecorder
from carctl.web import HudHub, create_app
from carctl.web.runs import add_runs_routes, runs_settings
from tests.hud_fixtures import SPECTATOR, TOKEN, RecordingSink, settings_for

AUTH = {"Authorization": f"Bearer {TOKEN}"}
CSV = (
    "Time;Speed;Maxspeed;Acceleration;Steering;Distance\n"
    "0.00;0.0;2.0;0.0;0.0;0.0\n0.05;0.5;2.0;10.0;0.01;0.025\n0.10;1.0;2.0;10.0;0.02;0.075\n"
)


@contextlib.asynccontextmanager
async def runs_hud(
    tmp_path: Path, **limits: Any
) -> AsyncIterator[tuple[TestClient[Any, Any], RunRecorder]]:
    config = Config.model_validate({"paths": {"data_dir": str(tmp_path)}})
    store = ParamStore()
    recorder = RunRecorder(config, store, lambda: 1.0)
    app = create_app(
        HudHub(), store=store, settings=settings_for(tmp_path, **limits), drive=RecordingSink()
    )
    add_runs_routes(app, runs_settings(config, recorder))
    client: TestClient[Any, Any] = TestClient(TestServer(app, host="127.0.0.1"))
    await client.start_server()
    try:
        yield client, recorder
    finally:
        await client.close()
        recorder.close()


def _files(tmp_path: Path) -> tuple[Path, Path]:
    tel = tmp_path / "telemetry"
    tel.mkdir()
    csv = tel / "telemetry-20260101-120000.csv"
    csv.write_text(CSV)
    recs = tmp_path / "recordings"
    recs.mkdir()
    mcap = recs / "run-20260101-120000.mcap"
    mcap.write_bytes(b"\x89MCAP0\r\n" + b"x" * 100)
    (recs / "notes.txt").write_text("not a run")
    return csv, mcap


async def test_list_and_download_need_the_token(tmp_path: Path) -> None:
    csv, mcap = _files(tmp_path)
    async with runs_hud(tmp_path) as (client, _):
        for path in (
            "/api/runs",
            f"/api/runs/telemetry/{csv.name}",
            f"/api/runs/recordings/{mcap.name}",
        ):
            assert (await client.get(path)).status == 401
            bad = await client.get(path, headers={"Authorization": "Bearer wrong"})
            assert bad.status == 403
            watcher = await client.get(path, headers={"Authorization": f"Bearer {SPECTATOR}"})
            assert watcher.status == 403  # runs are the driver's: files, places, tunings
        r = await client.get("/api/runs", headers=AUTH)
        assert r.status == 200
        data = await r.json()
        runs = {run["name"]: run for run in data["runs"]}
        assert set(runs) == {csv.name, mcap.name}  # notes.txt is not a run
        assert runs[csv.name]["kind"] == "telemetry" and runs[csv.name]["size"] == len(CSV)
        assert runs[mcap.name]["size"] == 108 and runs[mcap.name]["modified"]
        assert data["record"]["recording"] is False
        d = await client.get(f"/api/runs/recordings/{mcap.name}", headers=AUTH)
        assert d.status == 200 and await d.read() == mcap.read_bytes()
        assert "attachment" in d.headers["Content-Disposition"]


async def test_names_outside_the_run_folders_are_refused(tmp_path: Path) -> None:
    _files(tmp_path)
    (tmp_path / "secret.csv").write_text("x")
    async with runs_hud(tmp_path) as (client, _):
        for path in (
            "/api/runs/telemetry/..%2Fsecret.csv",
            "/api/runs/telemetry/.hidden.csv",
            "/api/runs/recordings/notes.txt",
            "/api/runs/params/params.json",
            "/api/runs/telemetry/missing.csv",
        ):
            r = await client.get(path, headers=AUTH)
            assert r.status in (400, 404), path


async def test_report_of_a_telemetry_run(tmp_path: Path) -> None:
    csv, mcap = _files(tmp_path)
    async with runs_hud(tmp_path) as (client, _):
        assert (await client.get(f"/api/runs/telemetry/{csv.name}/report")).status == 401
        r = await client.get(f"/api/runs/telemetry/{csv.name}/report", headers=AUTH)
        assert r.status == 200 and r.content_type == "text/html"
        html = await r.text()
        assert "<svg" in html and csv.stem in html
        r = await client.get(f"/api/runs/recordings/{mcap.name}/report", headers=AUTH)
        assert r.status == 400


async def test_record_switch(tmp_path: Path) -> None:
    async with runs_hud(tmp_path, record_debounce=0.0) as (client, recorder):
        assert (await client.post("/api/record", json={"action": "start"})).status == 401
        foreign = {**AUTH, "Origin": "http://evil.example"}
        r = await client.post("/api/record", json={"action": "start"}, headers=foreign)
        assert r.status == 403 and not recorder.recording
        r = await client.post("/api/record", json={"action": "bogus"}, headers=AUTH)
        assert r.status == 400 and not recorder.recording
        r = await client.post("/api/record", json={"action": "start"}, headers=AUTH)
        assert r.status == 200 and (await r.json())["record"]["recording"] is True
        assert recorder.recording
        r = await client.post("/api/record", json={"action": "toggle"}, headers=AUTH)
        assert (await r.json())["record"]["recording"] is False
        recorder.close()
        data = await (await client.get("/api/runs", headers=AUTH)).json()
        names = [run["name"] for run in data["runs"] if run["kind"] == "recordings"]
        assert len(names) == 1
        rec = read_recording(tmp_path / "recordings" / names[0])
        assert rec.complete and rec.snapshot is not None


async def test_runs_panel_in_the_browser(tmp_path: Path) -> None:
    """The page lists the runs with the token, downloads one and switches recording."""
    from tests.browser import missing, open_page

    if missing() is not None:
        pytest.skip(missing() or "")
    _, mcap = _files(tmp_path)
    async with (
        runs_hud(tmp_path, record_debounce=0.0) as (client, recorder),
        open_page(f"{client.make_url('/')}#token={TOKEN}") as page,
    ):
        await page.wait_for_selector(f"#runs-table td:text('{mcap.name}')")
        assert await page.locator("#runs-table tr").count() == 2
        row = page.locator("#runs-table tr", has_text=mcap.name)
        async with page.expect_download() as info:
            await row.locator("button", has_text="download").click()
        download = await info.value
        saved = tmp_path / "downloaded.mcap"
        await download.save_as(saved)
        assert saved.read_bytes() == mcap.read_bytes()
        await page.click("#rec-btn")
        await page.wait_for_selector("#rec-btn[aria-pressed='true']")
        assert recorder.recording
        await page.click("#rec-btn")
        await page.wait_for_selector("#rec-btn[aria-pressed='false']")
        assert not recorder.recording


async def test_record_switches_are_debounced(tmp_path: Path) -> None:
    """Each start makes a file: a switch within the debounce is refused, nothing changes."""
    async with runs_hud(tmp_path, record_debounce=1.0) as (client, recorder):
        r = await client.post("/api/record", json={"action": "start"}, headers=AUTH)
        assert r.status == 200 and recorder.recording
        for action in ("stop", "toggle", "start"):
            r = await client.post("/api/record", json={"action": action}, headers=AUTH)
            assert r.status == 429, action
            assert "switched" in (await r.json())["reason"]
            assert recorder.recording
        r = await client.post("/api/record", json={"action": "sideways"}, headers=AUTH)
        assert r.status == 400  # a bad action is told so, debounce or not
        recorder.close()
        assert len(list((tmp_path / "recordings").glob("run-*.mcap"))) == 1
