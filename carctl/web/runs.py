"""HUD routes for the car's runs: list, download, report, and the recording switch.

What the seed did over SSH (``toad.sh telemetry move/report``) from the phone: the
telemetry CSVs and MCAP recordings under ``paths.data_dir`` with size and date, each
downloadable, and a CSV's HTML report. Everything here needs the driver's token, downloads
included — a run shows where the car drove and how it was tuned. Names are checked
against one plain-file pattern and looked up inside their folder only, so no request
reaches a file outside the two run folders.

None of it may cost the control loop: the folder listing runs in a thread and is kept for
a second, downloads are sent by the kernel (sendfile), reports are rendered in worker
processes (:mod:`carctl.web.reports`), and the record switch is debounced, since each
start makes a file.
"""

from __future__ import annotations

import asyncio
import math
import re
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from aiohttp import web

from carctl.config import Config
from carctl.web.answers import refusal, secure
from carctl.web.api import json_body
from carctl.web.car_view import RecordSwitch
from carctl.web.keys import HUB, SETTINGS
from carctl.web.reports import ReportBusy, ReportJobs
from carctl.web.strict_json import one_line

NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,200}")
KINDS = {"telemetry": (".csv",), "recordings": (".mcap",)}
LISTING_TTL = 1.0  # s a folder listing is reused
SEND_CHUNK = 256 * 1024  # bytes of a report written per turn of the loop


@dataclass(frozen=True)
class RunsSettings:
    """Where the runs are, and the recorder the HUD's button switches."""

    folders: dict[str, Path]
    recorder: RecordSwitch | None = None


@dataclass
class RunsState:
    """What the runs routes keep between requests."""

    settings: RunsSettings
    reports: ReportJobs
    listing: tuple[float, list[dict[str, Any]]] | None = None
    last_switch: float = float("-inf")
    lock: asyncio.Lock = field(default_factory=asyncio.Lock)


RUNS = web.AppKey("runs", RunsState)


def list_runs(folders: dict[str, Path]) -> list[dict[str, Any]]:
    """Every run file, newest first, with kind, size (bytes) and modification time."""
    out: list[dict[str, Any]] = []
    for kind, folder in folders.items():
        if not folder.is_dir():
            continue
        for path in folder.iterdir():
            if path.suffix not in KINDS[kind] or not NAME.fullmatch(path.name):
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
    folders = request.app[RUNS].settings.folders
    if kind not in folders:
        raise refusal(web.HTTPNotFound, f"no run kind {one_line(kind, 40)!r}")
    if not NAME.fullmatch(name) or Path(name).suffix not in KINDS[kind]:
        raise refusal(web.HTTPBadRequest, "not a run file name")
    return folders[kind] / name


async def _existing(path: Path) -> Path:
    if not await asyncio.to_thread(path.is_file):
        raise refusal(web.HTTPNotFound, f"no run {path.name!r}")
    return path


async def _listing(state: RunsState) -> list[dict[str, Any]]:
    """The folders' listing, at most once a second however many ask."""
    async with state.lock:
        now = time.monotonic()
        if state.listing is None or now - state.listing[0] > LISTING_TTL:
            rows = await asyncio.to_thread(list_runs, state.settings.folders)
            state.listing = (time.monotonic(), rows)
        return state.listing[1]


def _record_status(recorder: RecordSwitch | None) -> dict[str, Any]:
    if recorder is None:
        return {"recording": False, "available": False}
    return dict(recorder.status())


async def get_runs(request: web.Request) -> web.Response:
    state = request.app[RUNS]
    rows = await _listing(state)
    return web.json_response({"runs": rows, "record": _record_status(state.settings.recorder)})


async def download(request: web.Request) -> web.FileResponse:
    path = await _existing(_run_path(request))
    return web.FileResponse(
        path,
        headers={
            "Content-Disposition": f'attachment; filename="{path.name}"',
            "Cache-Control": "no-store",
        },
    )


async def report(request: web.Request) -> web.StreamResponse:
    path = _run_path(request)
    if request.match_info["kind"] != "telemetry":
        raise refusal(web.HTTPBadRequest, "reports are made from telemetry CSVs")
    await _existing(path)
    jobs, counters = request.app[RUNS].reports, request.app[HUB].counters
    try:
        with jobs.slot(request.remote or ""):
            body = await jobs.render(path)
            counters.reports_rendered, counters.reports_cached = jobs.rendered, jobs.cache_hits
            return await _send_chunked(request, body)
    except ReportBusy as exc:
        counters.reports_refused += 1
        kind = web.HTTPTooManyRequests if exc.per_client else web.HTTPServiceUnavailable
        raise refusal(kind, str(exc), {"Retry-After": "2"}) from None
    except (OSError, ValueError) as exc:
        raise refusal(web.HTTPUnprocessableEntity, f"no report: {exc}") from None


async def _send_chunked(request: web.Request, body: bytes) -> web.StreamResponse:
    """A large body in pieces, each awaited: bounded work per turn of the loop."""
    response = web.StreamResponse(headers={"Cache-Control": "no-store"})
    response.content_type = "text/html"
    response.charset = "utf-8"
    response.content_length = len(body)
    secure(response)
    await response.prepare(request)
    view = memoryview(body)
    for start in range(0, len(body), SEND_CHUNK):
        await response.write(view[start : start + SEND_CHUNK])
    await response.write_eof()
    return response


ACTIONS = ("start", "stop", "toggle")


def _switch(recorder: RecordSwitch, action: str) -> None:
    if action == "start" or (action == "toggle" and not recorder.recording):
        recorder.start()
    else:
        recorder.stop()


async def post_record(request: web.Request) -> web.Response:
    """Body ``{"action": "start" | "stop" | "toggle"}``; answers the recorder's status."""
    state = request.app[RUNS]
    recorder = state.settings.recorder
    if recorder is None:
        raise refusal(web.HTTPConflict, "this HUD has no recorder")
    action = (await json_body(request)).get("action")
    if not isinstance(action, str) or action not in ACTIONS:
        raise refusal(web.HTTPBadRequest, 'action must be "start", "stop" or "toggle"')
    debounce = request.app[SETTINGS].limits.record_debounce
    since = time.monotonic() - state.last_switch
    if since < debounce:
        wait = debounce - since
        raise refusal(
            web.HTTPTooManyRequests,
            f"the recorder was switched {since:.1f} s ago; wait {wait:.1f} s",
            {"Retry-After": str(max(1, math.ceil(wait)))},
        )
    _switch(recorder, action)
    state.last_switch = time.monotonic()
    return web.json_response({"ok": True, "record": _record_status(recorder)})


async def _close_reports(app: web.Application) -> None:
    await app[RUNS].reports.close()


def add_runs_routes(app: web.Application, settings: RunsSettings) -> None:
    """Register the routes on ``app`` (before it starts)."""
    app[RUNS] = RunsState(settings, ReportJobs(app[SETTINGS].limits.report_jobs))
    app.on_cleanup.append(_close_reports)
    app.router.add_get("/api/runs", get_runs)
    app.router.add_get("/api/runs/{kind}/{name}", download)
    app.router.add_get("/api/runs/{kind}/{name}/report", report)
    app.router.add_post("/api/record", post_record)


def runs_settings(config: Config, recorder: RecordSwitch | None) -> RunsSettings:
    """The two run folders from the configuration."""
    return RunsSettings(
        folders={
            "telemetry": config.telemetry.resolved_dir(config.paths),
            "recordings": config.record.resolved_dir(config.paths),
        },
        recorder=recorder,
    )
