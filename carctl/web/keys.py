"""Typed application keys: everything the handlers share lives on the app, not in globals."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from aiohttp import web

from carctl.params import ParamStore
from carctl.web.auth import OriginRule, Tokens
from carctl.web.car_view import DeadmanSink
from carctl.web.hub import HudHub
from carctl.web.limits import AddressLimiter, ClientLog


@dataclass(frozen=True)
class HudLimits:
    """What one client may cost the car's loop (the ``[web]`` keys of the same names)."""

    max_clients: int = 8  # websockets at once
    max_connections: int = 512  # TCP connections at once
    max_in_flight: int = 32  # HTTP requests being handled at once
    max_waiting: int = 64  # HTTP requests over their rate held back at once; more: closed
    ws_rate: float = 50.0  # messages/s per websocket; the burst is 2 s worth
    http_rate: float = 20.0  # requests/s per client address; the burst is 2 s worth
    throttle_grace: float = 2.0  # s over the rate before a client is disconnected
    auth_timeout: float = 5.0  # s a new websocket has to send its token
    idle_timeout: float = 10.0  # s for a request head; a request body gets as long
    report_jobs: int = 1  # reports rendered at once, each in a worker process
    record_debounce: float = 1.0  # s between two record switches from the HUD
    param_queue: int = 8  # parameter changes one websocket may have waiting to be saved


@dataclass(frozen=True)
class HudSettings:
    """What create_app was given: tokens, the origin rule, rates and limits."""

    tokens: Tokens
    presets_dir: Path
    origins: OriginRule = field(default_factory=OriginRule)
    clock: Callable[[], float] = time.monotonic  # the supervisor's, for dead-man beats
    telemetry_hz: float = 30.0
    scan_hz: float = 15.0
    limits: HudLimits = field(default_factory=HudLimits)


@dataclass
class Clients:
    """The open websockets, so shutdown can close them with 'going away'."""

    sockets: set[web.WebSocketResponse] = field(default_factory=set)
    ids: dict[web.WebSocketResponse, str] = field(default_factory=dict)
    opening: int = 0  # handshakes under way, counted against the cap


@dataclass
class Guards:
    """The app's limiters and its rate-limited log of client problems."""

    http: AddressLimiter
    client_log: ClientLog
    in_flight: int = 0
    waiting: int = 0  # requests held back for their turn


@dataclass(frozen=True)
class Drive:
    """Where hold-to-drive goes; ``sink`` None: this HUD cannot drive (a replay)."""

    sink: DeadmanSink | None


HUB = web.AppKey("hub", HudHub)
STORE = web.AppKey("store", ParamStore)
SETTINGS = web.AppKey("settings", HudSettings)
CLIENTS = web.AppKey("clients", Clients)
GUARDS = web.AppKey("guards", Guards)
DRIVE = web.AppKey("drive", Drive)
