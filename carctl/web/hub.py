"""HudHub: where the runtime drops its newest values and the websocket senders pick them up.

The runtime must never wait for a browser. It calls the ``publish_*`` methods (plain
synchronous calls on the event loop, O(1)); the hub keeps only the newest value of each
kind with a version number and wakes the senders. Each client's sender sends the newest
version it has not sent yet, so a slow client skips frames instead of queueing them, and
memory never grows with the number or slowness of clients. Heavy work (thinning a scan)
happens lazily, at most once per version, and not at all when nobody watches. Safety
events are the exception to "newest only": the last ``max_events`` are kept and sent as a
list, so a client that connects late still sees why the car stopped.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from carctl.messages import DriveRequest, Scan
from carctl.safety.events import SafetyEvent
from carctl.web.scanview import scan_frame


def dumps(msg: dict[str, Any]) -> str:
    return json.dumps(msg, separators=(",", ":"), allow_nan=False)


def json_safe(value: Any) -> Any:
    """Telemetry cells as JSON: non-finite floats become null (JSON has no NaN/inf)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, bool | int | float | str) or value is None:
        return value
    return str(value)


@dataclass
class HubCounters:
    """What the HUD server did, for /api/stats, tests and the bench."""

    clients: int = 0
    connections: int = 0
    dropped_messages: int = 0
    refused_messages: int = 0
    telemetry_published: int = 0
    scans_published: int = 0
    events_published: int = 0
    frames_sent: int = 0
    frames_skipped: int = 0
    # What the limits did (issue 20): each refusal is counted, never logged one by one.
    auth_refused: int = 0  # websockets closed: a message before a valid token, or too slow
    clients_refused: int = 0  # websockets refused at the handshake: the client cap
    connections_refused: int = 0  # TCP connections closed at once: caps, or over its rate
    origin_refused: int = 0
    ws_throttled: int = 0  # messages made to wait for their turn
    ws_disconnected: int = 0  # websockets closed for staying over their rate
    http_unauthorized: int = 0
    http_throttled: int = 0
    http_disconnected: int = 0
    http_busy: int = 0  # refused: too many requests in flight
    bad_input: int = 0  # refused with 400: odd JSON, names, types
    internal_errors: int = 0
    reports_rendered: int = 0
    reports_cached: int = 0
    reports_refused: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class LapBook:
    """Lap times derived from the rows' ``Lap`` / ``LapTime``, so late clients see them too."""

    times: list[float] = field(default_factory=list)
    seen_lap: int = 0

    def update(self, row: dict[str, Any]) -> None:
        lap, lap_time = row.get("Lap"), row.get("LapTime")
        if not isinstance(lap, int) or lap <= self.seen_lap:
            if isinstance(lap, int) and lap < self.seen_lap:  # a new run started
                self.times.clear()
                self.seen_lap = lap
            return
        self.seen_lap = lap
        if isinstance(lap_time, int | float) and math.isfinite(lap_time):
            self.times.append(float(lap_time))

    def summary(self) -> dict[str, Any]:
        if not self.times:
            return {"count": self.seen_lap, "last": None, "best": None, "avg": None}
        return {
            "count": self.seen_lap,
            "last": self.times[-1],
            "best": min(self.times),
            "avg": sum(self.times) / len(self.times),
        }


class HudHub:
    """The runtime-facing side of the HUD: newest telemetry, newest scan, safety events."""

    def __init__(
        self,
        *,
        scan_points: int = 360,
        max_events: int = 20,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.scan_points = scan_points
        self.counters = HubCounters()
        self._clock = clock
        self._version = 0
        self._changed = asyncio.Event()
        self._telemetry: dict[str, Any] | None = None
        self.telemetry_version = 0
        self._scan: tuple[Scan, DriveRequest | None] | None = None
        self.scan_version = 0
        self._text_cache: dict[str, tuple[int, str]] = {}
        self.params: dict[str, Any] = {}
        self.params_change: dict[str, Any] = {"changed": {}, "source": ""}
        self.params_version = 0
        self.laps = LapBook()
        self.events: deque[dict[str, Any]] = deque(maxlen=max_events)
        self.events_version = 0

    @property
    def version(self) -> int:
        """Increases on every publish; senders wait for it to pass what they have sent."""
        return self._version

    def _notify(self) -> None:
        self._version += 1
        self._changed.set()
        self._changed = asyncio.Event()

    async def wait_newer(self, version: int) -> int:
        """Return the hub's version once it is newer than ``version``."""
        while self._version <= version:
            await self._changed.wait()
        return self._version

    def publish_telemetry(self, row: dict[str, Any]) -> None:
        """The newest telemetry row (``TelemetryRow.as_dict()`` plus any extra keys)."""
        clean = {str(k): json_safe(v) for k, v in row.items()}
        self.laps.update(clean)
        self._telemetry = clean
        self.telemetry_version += 1
        self.counters.telemetry_published += 1
        self._notify()

    def publish_scan(self, scan: Scan, request: DriveRequest | None) -> None:
        """The newest scan and the driver's request for it; thinned only when sent."""
        self._scan = (scan, request)
        self.scan_version += 1
        self.counters.scans_published += 1
        self._notify()

    def publish_event(self, event: SafetyEvent, time: float | None = None) -> None:
        """A safety event (a fault, an emergency stop, ...); ``time`` is where it falls on
        the telemetry's own time axis (its ``Time`` column), else the event's own time."""
        self.events.append(
            {
                "time": json_safe(round(event.time if time is None else time, 3)),
                "kind": event.kind.value,
                "reason": event.reason,
            }
        )
        self.events_version += 1
        self.counters.events_published += 1
        self._notify()

    def publish_params(self, values: dict[str, Any], changed: dict[str, Any], source: str) -> None:
        """Accepted parameter values, echoed to every client."""
        self.params = {k: json_safe(v) for k, v in values.items()}
        self.params_change = {"changed": changed, "source": source}
        self.params_version += 1
        self._notify()

    def _cached(
        self, kind: str, version: int, build: Callable[[], dict[str, Any] | None]
    ) -> str | None:
        """Each version is serialised once, however many clients it is sent to."""
        hit = self._text_cache.get(kind)
        if hit is None or hit[0] != version:
            msg = build()
            if msg is None:
                return None
            hit = (version, dumps(msg))
            self._text_cache[kind] = hit
        return hit[1]

    def telemetry_message(self) -> dict[str, Any] | None:
        row = self._telemetry
        if row is None:
            return None
        return {
            "type": "telemetry",
            "seq": self.telemetry_version,
            "server_time": round(self._clock(), 4),
            "row": row,
            "laps": self.laps.summary(),
        }

    def telemetry_text(self) -> str | None:
        """The newest row as JSON, serialised once however many clients receive it."""
        return self._cached("telemetry", self.telemetry_version, self.telemetry_message)

    def scan_message(self) -> dict[str, Any] | None:
        if self._scan is None:
            return None
        scan, request = self._scan
        frame = scan_frame(scan, request, self.scan_points)
        frame["seq"] = self.scan_version
        return frame

    def scan_text(self) -> str | None:
        """The thinned scan as JSON; thinned only when a client wants it, once per scan."""
        return self._cached("scan", self.scan_version, self.scan_message)

    def events_message(self) -> dict[str, Any]:
        return {"type": "events", "seq": self.events_version, "events": list(self.events)}

    def events_text(self) -> str:
        return self._cached("events", self.events_version, self.events_message) or "{}"

    def params_message(self) -> dict[str, Any]:
        return {"type": "params", "values": self.params, **self.params_change}

    def params_text(self) -> str:
        return self._cached("params", self.params_version, self.params_message) or "{}"
