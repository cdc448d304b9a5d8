"""The supervisor's trips of a simulated run, with where the car was: ``safety_trips``.

The car's core logs each trip (:class:`carctl.safety.events.SafetyLog`); the simulator
knows the true pose. Fast mode looks after every control tick, the real-time modes after
every physics step, so a trip's position is the car's within a few centimetres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from carctl.safety.events import SafetyEvent, SafetyEventLog
from carctl.sim.world import World

TRIPS_SHOWN = 5  # trips reported in full (all are counted)


@dataclass(frozen=True)
class TripAt:
    """A safety event with where the simulated car was when it happened."""

    event: SafetyEvent
    x: float
    y: float
    speed: float

    def to_json(self) -> dict[str, Any]:
        return {
            "time": round(self.event.time, 3),
            "kind": self.event.kind.value,
            "reason": self.event.reason,
            "x": round(self.x, 3),
            "y": round(self.y, 3),
            "speed": round(self.speed, 3),
        }


class TripWatch:
    """Counts each new trip of ``log`` and pairs the first few with the world's pose when
    :meth:`look` sees them (low-battery warnings are events, not trips)."""

    def __init__(self, log: SafetyEventLog, world: World) -> None:
        self.log = log
        self.world = world
        self.trips: list[TripAt] = []
        self.count = 0
        self._seen = 0

    def look(self) -> None:
        log = self.log
        if len(log) == self._seen:
            return
        new = [e for e in log.since(self._seen) if e.trips]
        self._seen = len(log)
        self.count += len(new)
        room = TRIPS_SHOWN - len(self.trips)
        if new and room > 0:
            s = self.world.state
            self.trips += [TripAt(e, s.x, s.y, s.speed) for e in new[:room]]

    def to_json(self) -> dict[str, Any]:
        self.look()
        return {"count": self.count, "first": [t.to_json() for t in self.trips]}
