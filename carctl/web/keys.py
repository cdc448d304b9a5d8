"""Typed application keys: everything the handlers share lives on the app, not in globals."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from aiohttp import web

from carctl.params import ParamStore
from carctl.web.hub import HudHub


@dataclass(frozen=True)
class HudSettings:
    """What create_app was given: the token, the origin rule, rates and the sinks."""

    token: str
    allowed_origins: frozenset[str] | None  # None: same host as the request
    presets_dir: Path
    on_heartbeat: Callable[[str, float], object]
    on_release: Callable[[str], object]
    clock: Callable[[], float]
    telemetry_hz: float = 30.0
    scan_hz: float = 15.0


@dataclass
class Clients:
    """The open websockets, so shutdown can close them with 'going away'."""

    sockets: set[web.WebSocketResponse] = field(default_factory=set)
    ids: dict[web.WebSocketResponse, str] = field(default_factory=dict)


HUB = web.AppKey("hub", HudHub)
STORE = web.AppKey("store", ParamStore)
SETTINGS = web.AppKey("settings", HudSettings)
CLIENTS = web.AppKey("clients", Clients)
