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

from carctl.messages import DriveRequest, Scan
from carctl.telemetry import TelemetryFrame
from carctl.telemetry.stats import TelemetryStats
from carctl.web.car_view import CarView
from carctl.web.hub import HudHub
from carctl.web.raceview import (
    RacelineLike,
    RaceMapLike,
    RacePlanSource,
    race_cells,
    race_debug,
)

MAX_EVENTS_PER_TURN = 20


def hud_row(
    frame_row: dict[str, Any],
    filters: Mapping[str, str],
    grip: Mapping[str, float | bool | None] | None = None,
) -> dict[str, Any]:
    """A telemetry row plus what the HUD shows beside it: the dead-man, each filter and
    the grip estimate."""
    row = dict(frame_row)
    row["Deadman"] = filters.get("deadman", "")
    for name, state in filters.items():
        row[f"Filter.{name}"] = state
    if grip is not None:
        row["GripEstimate"] = grip.get("estimate")
        row["FrictionUsed"] = grip.get("used")
        row["GripAdapting"] = bool(grip.get("adapting"))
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


Plan = tuple[RaceMapLike | None, RacelineLike | None]


class RaceRelay:
    """The race view's share of a feed turn: the pose cells into the row, the map and
    raceline when the race driver has new ones (compared by identity, O(1)), the lap table.

    The driver is read as ``car.driver`` when the car has one (the runtime's car does);
    any other driver, or a car without one, adds nothing."""

    def __init__(self, hub: HudHub, car: CarView) -> None:
        self.hub, self.car = hub, car
        self.plan: Plan = (None, None)

    def relay(self, row: dict[str, Any], scan: Scan | None, request: DriveRequest | None) -> None:
        race = race_debug(request)
        row.update(race_cells(race))
        source = getattr(self.car, "driver", None)
        plan: Plan = (None, None)
        if isinstance(source, RacePlanSource):
            plan = (source.race_map, source.raceline)
        if plan[0] is not self.plan[0] or plan[1] is not self.plan[1]:
            self.plan = plan  # a new map or line, or another driver: no map any more
            self.hub.publish_race_plan(*plan)
        before = self.hub.race_laps.version
        if race:
            self.hub.race_laps.update(row, race, scan)
        if self.hub.race_laps.version != before:
            self.hub.publish_race_laps()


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
    race = RaceRelay(hub, car)
    while True:
        current = make_frame()
        if events.origin is None:
            events.origin = current.time
        row = hud_row(stats.update(current).as_dict(), car.safety_filters(), car.grip())
        scan, request = car.latest_scan(), car.latest_request()
        race.relay(row, scan, request)
        hub.publish_telemetry(row)
        if scan is not None and (last is None or last[0] is not scan or last[1] is not request):
            last = (scan, request)  # a scan already sent is not thinned and sent again
            hub.publish_scan(scan, request)
        events.relay()
        await asyncio.sleep(interval)
