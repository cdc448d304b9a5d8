"""HUD routes for the car's runs: list, download, report, and the recording switch.

What the seed did over SSH (``toad.sh telemetry move/report``) from the phone: the
telemetry CSVs and MCAP recordings under ``paths.data_dir`` with size and date, each
downloadable, and a CSV's HTML report (rendered in a worker thread: a 30-minute run takes
a few hundred ms, which the control loop must not wait for). Everything here needs the
HUD token, downloads included — a run shows where the car drove and how it was tuned.
Names are checked against one plain-file pattern and looked up inside their folder only,
so no request reaches a file outside the two run folders.
"""

from __future__ import annotations

import asyncio
import re
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from aiohttp import web

from carctl.config import Config
from carctl.record.recorder import RunRecorder
from carctl.web.auth import origin_ok, require_token
from carctl.web.keys import SETTINGS

NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,200}$")
KINDS = {"telemetry": (".csv",), "recordings": (".mcap",)}


@dataclass(frozen=True)
class RunsSettings:
    """Where the runs are, and the recorder the HUD's button switches."""

    folders: dict[str, Path]
    recorder: RunRecorder | None = None


RUNS = web.AppKey("runs", RunsSettings)


def _auth(request: web.Request, mutating: bool = False) -> None:
    settings = request.app[SETTINGS]
    if mutating and not origin_ok(request, settings.allowed_origins):
        raise web.HTTPForbidden(text="origin not allowed")
    require_token(request, settings.token)


def list_runs(folders: dict[str, Path]) -> list[dict[str, Any]]:
    """Every run file, newest first, with kind, size (bytes) and modification time."""
    out: list[dict[str, Any]] = []
    for kind, folder in folders.items():
        if not folder.is_dir():
            continue
        for path in folder.iterdir():
            if path.suffix not in KINDS[kind] or not NAME.match(path.name):
                continue
            try:
                st = path.stat()
            except OSError:
                continue  # vanished between listing and stat
            if not path.is_file():
                continue
            modified = datetime.fromtimestamp(st.st_mtime, UTC)
            out.append(
                {
                    "kind": kind,
                    "name": path.name,
                    "size": st.st_size,
                    "modified": modified.isoformat(timespec="seconds"),
                    "mtime": st.st_mtime,
                }
            )
    out.sort(key=lambda r: (-float(r["mtime"]), str(r["name"])))
    return out


def _run_path(request: web.Request) -> Path:
    kind = request.match_info["kind"]
    name = request.match_info["name"]
    folders = request.app[RUNS].folders
    if kind not in folders:
        raise web.HTTPNotFound(text=f"no run kind {kind!r}")
    if not NAME.match(name) or Path(name).suffix not in KINDS[kind]:
        raise web.HTTPBadRequest(text="not a run file name")
    path = folders[kind] / name
    if not path.is_file():
        raise web.HTTPNotFound(text=f"no run {name!r}")
    return path


async def get_runs(request: web.Request) -> web.Response:
    _auth(request)
    runs = request.app[RUNS]
    rows = await asyncio.to_thread(list_runs, runs.folders)
    status = runs.recorder.status() if runs.recorder else {"recording": False, "available": False}
    return web.json_response({"runs": rows, "record": status})


async def download(request: web.Request) -> web.FileResponse:
    _auth(request)
    path = _run_path(request)
    return web.FileResponse(
        path,
        headers={
            "Content-Disposition": f'attachment; filename="{path.name}"',
            "Cache-Control": "no-store",
        },
    )


def _render(path: Path) -> str:
    from carctl.report.html import render_report
    from carctl.report.runs import read_run

    return render_report([read_run(path)])


async def report(request: web.Request) -> web.Response:
    _auth(request)
    path = _run_path(request)
    if request.match_info["kind"] != "telemetry":
        raise web.HTTPBadRequest(text="reports are made from telemetry CSVs")
    try:
        html = await asyncio.to_thread(_render, path)
    except (OSError, ValueError) as exc:
        raise web.HTTPUnprocessableEntity(text=f"no report: {exc}") from None
    return web.Response(text=html, content_type="text/html", headers={"Cache-Control": "no-store"})


async def post_record(request: web.Request) -> web.Response:
    """Body ``{"action": "start" | "stop" | "toggle"}``; answers the recorder's status."""
    _auth(request, mutating=True)
    recorder = request.app[RUNS].recorder
    if recorder is None:
        raise web.HTTPConflict(text="this HUD has no recorder")
    try:
        body = await request.json()
    except ValueError:
        raise web.HTTPBadRequest(text="expected a JSON object") from None
    action = body.get("action") if isinstance(body, dict) else None
    if action == "start":
        recorder.start()
    elif action == "stop":
        recorder.stop()
    elif action == "toggle":
        recorder.toggle()
    else:
        raise web.HTTPBadRequest(text='action must be "start", "stop" or "toggle"')
    return web.json_response({"ok": True, "record": recorder.status()})


def add_runs_routes(app: web.Application, settings: RunsSettings) -> None:
    """Register the routes on ``app`` (before it starts)."""
    app[RUNS] = settings
    app.router.add_get("/api/runs", get_runs)
    app.router.add_get("/api/runs/{kind}/{name}", download)
    app.router.add_get("/api/runs/{kind}/{name}/report", report)
    app.router.add_post("/api/record", post_record)


def runs_settings(config: Config, recorder: RunRecorder | None) -> RunsSettings:
    """The two run folders from the configuration."""
    return RunsSettings(
        folders={
            "telemetry": config.telemetry.resolved_dir(config.paths),
            "recordings": config.record.resolved_dir(config.paths),
        },
        recorder=recorder,
    )
