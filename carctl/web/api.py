"""HTTP handlers: the page, the parameter schema and values, changes, and presets.

Tokens and Origin are checked before any of these run (:mod:`carctl.web.app`). Bodies are
read with a size and a time limit and parsed strictly (:mod:`carctl.web.strict_json`).
Parameter changes go through ``ParamStore.update_async`` (typed strictly, all or nothing,
saved in a thread before they apply); a refused change answers 400 with the reason and
applies nothing. The schema never changes while the car runs, so it is serialised once.
Presets are ``diff_from_defaults`` JSON files written atomically in a thread.
"""

from __future__ import annotations

import asyncio
import json
import re
from pathlib import Path
from typing import Any

from aiohttp import web

from carctl import params as P
from carctl.files import write_atomically
from carctl.web.answers import refusal
from carctl.web.keys import GUARDS, HUB, SETTINGS, STORE
from carctl.web.strict_json import BadInput, loads_object

STATIC_DIR = Path(__file__).with_name("static")
PRESET_NAME = re.compile(r"[A-Za-z0-9_-]{1,40}")
MAX_BODY = 64 * 1024
MAX_CHANGES = 64  # parameters in one change (there are fewer than 100 in all)
SCHEMA = web.AppKey("schema", bytes)


def flat_values(values: P.LiveParams) -> dict[str, Any]:
    return {f"{g}.{k}": v for g, group in values.model_dump().items() for k, v in group.items()}


def _bad(reason: str) -> web.HTTPException:
    return refusal(web.HTTPBadRequest, reason)


def _not_saved(exc: OSError) -> web.HTTPException:
    return refusal(
        web.HTTPInternalServerError, f"not saved, nothing applied: {exc.strerror or exc}"
    )


async def json_body(request: web.Request) -> dict[str, Any]:
    """The body as a JSON object: at most MAX_BODY bytes, within the idle timeout."""
    if request.content_length is not None and request.content_length > MAX_BODY:
        raise _bad(f"body larger than {MAX_BODY // 1024} KB")
    timeout = request.app[SETTINGS].limits.idle_timeout
    try:
        async with asyncio.timeout(timeout):
            raw = await request.read()
    except TimeoutError:
        raise refusal(web.HTTPRequestTimeout, f"body not received within {timeout:g} s") from None
    except web.HTTPRequestEntityTooLarge:
        raise _bad(f"body larger than {MAX_BODY // 1024} KB") from None
    return loads_object(raw) if raw else {}


def _preset_path(request: web.Request) -> Path:
    name = request.match_info["name"]
    if not PRESET_NAME.fullmatch(name):
        raise _bad("preset names are 1-40 letters, digits, '-' or '_'")
    return request.app[SETTINGS].presets_dir / f"{name}.json"


def _changes(data: dict[str, Any]) -> dict[str, Any]:
    if not data:
        raise BadInput("expected {name: value, ...}")
    if len(data) > MAX_CHANGES:
        raise BadInput(f"more than {MAX_CHANGES} parameters in one change")
    return data


async def index(request: web.Request) -> web.FileResponse:
    return web.FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-cache"})


async def get_schema(request: web.Request) -> web.Response:
    return web.Response(body=request.app[SCHEMA], content_type="application/json")


async def get_params(request: web.Request) -> web.Response:
    return web.json_response(request.app[HUB].params)


async def post_params(request: web.Request) -> web.Response:
    """Body ``{"name" or "group.name": value, ...}``; all applied or none."""
    changes = _changes(await json_body(request))
    try:
        accepted = await request.app[STORE].update_async(changes, source="hud")
    except P.ParamError as exc:
        raise _bad(str(exc)) from None
    except OSError as exc:
        raise _not_saved(exc) from None
    return web.json_response({"ok": True, "accepted": accepted})


async def post_reset(request: web.Request) -> web.Response:
    """Body ``{"names": [...]}`` of parameters or whole groups; no names resets all."""
    names = (await json_body(request)).get("names")
    if names is not None and not (
        isinstance(names, list)
        and len(names) <= MAX_CHANGES
        and all(isinstance(n, str) for n in names)
    ):
        raise _bad("names must be a list of parameter or group names")
    try:
        await request.app[STORE].reset_async(names)
    except P.ParamError as exc:
        raise _bad(str(exc)) from None
    except OSError as exc:
        raise _not_saved(exc) from None
    return web.json_response({"ok": True})


def _preset_names(folder: Path) -> list[str]:
    if not folder.is_dir():
        return []
    return sorted(p.stem for p in folder.glob("*.json") if PRESET_NAME.fullmatch(p.stem))


async def list_presets(request: web.Request) -> web.Response:
    names = await asyncio.to_thread(_preset_names, request.app[SETTINGS].presets_dir)
    return web.json_response(names)


async def save_preset(request: web.Request) -> web.Response:
    path = _preset_path(request)
    diff = P.diff_from_defaults(request.app[STORE].current)
    text = json.dumps(diff, indent=2, sort_keys=True) + "\n"
    try:
        await asyncio.to_thread(write_atomically, path, text)
    except OSError as exc:
        raise refusal(web.HTTPInternalServerError, f"not saved: {exc.strerror or exc}") from None
    return web.json_response({"ok": True, "name": path.stem})


async def load_preset(request: web.Request) -> web.Response:
    """Load a preset over the defaults (a preset is a complete setting, not a patch)."""
    path = _preset_path(request)
    if not await asyncio.to_thread(path.is_file):
        raise refusal(web.HTTPNotFound, f"no preset {path.stem!r}")
    store = request.app[STORE]
    try:
        values = await asyncio.to_thread(P.read_params_file, path)
        await store.update_async(flat_values(values), source=f"preset {path.stem}")
    except P.ParamError as exc:
        raise _bad(str(exc)) from None
    except OSError as exc:
        raise _not_saved(exc) from None
    return web.json_response({"ok": True, "name": path.stem})


async def get_stats(request: web.Request) -> web.Response:
    stats = request.app[HUB].counters.as_dict()
    stats["log_suppressed"] = request.app[GUARDS].client_log.total_suppressed
    return web.json_response(stats)


def add_routes(app: web.Application) -> None:
    app[SCHEMA] = json.dumps(P.schema()).encode("utf-8")  # built once, not per request
    app.router.add_get("/", index)
    app.router.add_get("/api/params/schema", get_schema)
    app.router.add_get("/api/params", get_params)
    app.router.add_post("/api/params", post_params)
    app.router.add_post("/api/params/reset", post_reset)
    app.router.add_get("/api/presets", list_presets)
    app.router.add_post("/api/presets/{name}", save_preset)
    app.router.add_post("/api/presets/{name}/load", load_preset)
    app.router.add_get("/api/stats", get_stats)
    app.router.add_static("/static", STATIC_DIR, append_version=False)
