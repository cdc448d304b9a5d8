"""The car → HUD feed: a telemetry row every interval, the newest scan with its request,
and each new safety event once.

A separate task reading what the car already holds (through :class:`CarView`), so the
control loop and the pipeline never call into the web layer. Its own
:class:`TelemetryStats` keeps the HUD's rows independent of whether a CSV is being written.
Every turn is bounded: one row, one scan reference, and at most :data:`MAX_EVENTS_PER_TURN`
events (a burst of faults is shown over the next turns, never all at once).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping
from typing import Any

from carctl.telemetry import TelemetryFrame
from carctl.telemetry.stats import TelemetryStats
from carctl.web.car_view import CarView
from carctl.web.hub import HudHub

MAX_EVENTS_PER_TURN = 20


def hud_row(frame_row: dict[str, Any], filters: Mapping[str, str]) -> dict[str, Any]:
    """A telemetry row plus what the HUD shows beside it: the dead-man and each filter."""
    row = dict(frame_row)
    row["Deadman"] = filters.get("deadman", "")
    for name, state in filters.items():
        row[f"Filter.{name}"] = state
    return row


class EventRelay:
    """Publishes the car's safety events once each, on the telemetry's time axis."""

    def __init__(self, hub: HudHub, car: CarView) -> None:
        self.hub, self.car = hub, car
        self.seen = 0
        self.origin: float | None = None  # the runtime time of the first telemetry row

    def relay(self) -> int:
        events = self.car.safety_events()
        end = min(len(events), self.seen + MAX_EVENTS_PER_TURN)
        if end <= self.seen:
            return 0
        fresh = events[self.seen : end]
        for event in fresh:
            at = event.time - self.origin if self.origin is not None else None
            self.hub.publish_event(event, at)
        self.seen = end
        return len(fresh)


async def feed(
    hub: HudHub,
    car: CarView,
    stats: TelemetryStats,
    interval: float,
    frame: Callable[[], TelemetryFrame] | None = None,
) -> None:
    """Publish until cancelled; ``frame`` adds e.g. the simulator's truth to the car's."""
    make_frame = frame or car.telemetry_frame
    events = EventRelay(hub, car)
    last: tuple[object, object] | None = None
    while True:
        current = make_frame()
        if events.origin is None:
            events.origin = current.time
        row = stats.update(current).as_dict()
        hub.publish_telemetry(hud_row(row, car.safety_filters()))
        scan, request = car.latest_scan(), car.latest_request()
        if scan is not None and (last is None or last[0] is not scan or last[1] is not request):
            last = (scan, request)  # a scan already sent is not thinned and sent again
            hub.publish_scan(scan, request)
        events.relay()
        await asyncio.sleep(interval)
