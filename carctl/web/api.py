"""HTTP handlers: the page, the parameter schema and values, changes, and presets.

Parameter changes go through ``ParamStore.update`` (pydantic-validated, all or nothing); a
refused change answers 400 with the reason and applies nothing. Presets are
``diff_from_defaults`` JSON files written with ``write_atomically``, so a kill during the
save never leaves a half-written preset.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from aiohttp import web

from carctl import params as P
from carctl.web.auth import origin_ok, require_token
from carctl.web.keys import HUB, SETTINGS, STORE

STATIC_DIR = Path(__file__).with_name("static")
PRESET_NAME = re.compile(r"^[A-Za-z0-9_-]{1,40}$")
MAX_BODY = 64 * 1024


def flat_values(values: P.LiveParams) -> dict[str, Any]:
    return {f"{g}.{k}": v for g, group in values.model_dump().items() for k, v in group.items()}


def _bad(reason: str) -> web.HTTPBadRequest:
    return web.HTTPBadRequest(
        text=json.dumps({"ok": False, "reason": reason}), content_type="application/json"
    )


def _not_saved(exc: OSError) -> web.HTTPInternalServerError:
    reason = f"not saved, nothing applied: {exc.strerror or exc}"
    return web.HTTPInternalServerError(
        text=json.dumps({"ok": False, "reason": reason}), content_type="application/json"
    )


def _mutating(request: web.Request) -> None:
    settings = request.app[SETTINGS]
    if not origin_ok(request, settings.allowed_origins):
        raise web.HTTPForbidden(text="origin not allowed")
    require_token(request, settings.token)


async def _json_object(request: web.Request) -> dict[str, Any]:
    if request.content_length is not None and request.content_length > MAX_BODY:
        raise _bad("body too large")
    try:
        data = json.loads(await request.text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise _bad(f"not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise _bad("expected a JSON object")
    return data


def _preset_path(request: web.Request) -> Path:
    name = request.match_info["name"]
    if not PRESET_NAME.match(name):
        raise _bad("preset names are 1-40 letters, digits, '-' or '_'")
    return request.app[SETTINGS].presets_dir / f"{name}.json"


async def index(request: web.Request) -> web.FileResponse:
    return web.FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-cache"})


async def get_schema(request: web.Request) -> web.Response:
    return web.json_response(P.schema())


async def get_params(request: web.Request) -> web.Response:
    return web.json_response(flat_values(request.app[STORE].current))


async def post_params(request: web.Request) -> web.Response:
    """Body ``{"name" or "group.name": value, ...}``; all applied or none."""
    _mutating(request)
    changes = await _json_object(request)
    try:
        accepted = request.app[STORE].update(changes, source="hud")
    except P.ParamError as exc:
        raise _bad(str(exc)) from None
    except OSError as exc:
        raise _not_saved(exc) from None
    return web.json_response({"ok": True, "accepted": accepted})


async def post_reset(request: web.Request) -> web.Response:
    """Body ``{"names": [...]}`` of parameters or whole groups; no names resets all."""
    _mutating(request)
    names = (await _json_object(request)).get("names")
    if names is not None and not (
        isinstance(names, list) and all(isinstance(n, str) for n in names)
    ):
        raise _bad("names must be a list of parameter or group names")
    try:
        request.app[STORE].reset(names)
    except P.ParamError as exc:
        raise _bad(str(exc)) from None
    return web.json_response({"ok": True})


async def list_presets(request: web.Request) -> web.Response:
    folder = request.app[SETTINGS].presets_dir
    names = sorted(p.stem for p in folder.glob("*.json")) if folder.is_dir() else []
    return web.json_response(names)


async def save_preset(request: web.Request) -> web.Response:
    _mutating(request)
    path = _preset_path(request)
    diff = P.diff_from_defaults(request.app[STORE].current)
    P.write_atomically(path, json.dumps(diff, indent=2, sort_keys=True) + "\n")
    return web.json_response({"ok": True, "name": path.stem})


async def load_preset(request: web.Request) -> web.Response:
    """Load a preset over the defaults (a preset is a complete setting, not a patch)."""
    _mutating(request)
    path = _preset_path(request)
    if not path.is_file():
        raise web.HTTPNotFound(text=f"no preset {path.stem!r}")
    try:
        values = P.read_params_file(path)
        request.app[STORE].update(flat_values(values), source=f"preset {path.stem}")
    except P.ParamError as exc:
        raise _bad(str(exc)) from None
    return web.json_response({"ok": True, "name": path.stem})


async def get_stats(request: web.Request) -> web.Response:
    return web.json_response(request.app[HUB].counters.as_dict())


def add_routes(app: web.Application) -> None:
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
