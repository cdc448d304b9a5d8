"""Safety events: each time the supervisor trips (a fault latched, the emergency stop).

An append-only record the runtime keeps so the HUD can show faults as they happen and a
simulated run can report every trip (``safety_trips``): a tune that would trip the car's
e-stop on the track must be visible before it ever reaches the car.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import overload


class SafetyEventKind(StrEnum):
    FAULT = "fault"  # a watchdog, pipeline, VESC or command fault: brakes and latches
    ESTOP = "estop"  # an object inside the stopping distance: brakes while it is there
    BATTERY = "battery"  # the pack reached its cut-off voltage


@dataclass(frozen=True)
class SafetyEvent:
    time: float
    kind: SafetyEventKind
    reason: str


class SafetyLog(Sequence[SafetyEvent]):
    """The events of a run: all of them counted (``total``), the first ``keep`` kept in full.

    Readers remember how many they have seen (``len``) and read the rest; an event once
    appended never changes, so that is safe between loop turns without copying. Beyond
    ``keep`` only the count grows, so a car that trips all afternoon cannot grow memory.
    """

    def __init__(self, keep: int = 1000) -> None:
        self._events: list[SafetyEvent] = []
        self._keep = keep
        self.total = 0
        self.by_kind: dict[SafetyEventKind, int] = dict.fromkeys(SafetyEventKind, 0)

    def append(self, event: SafetyEvent) -> None:
        self.total += 1
        self.by_kind[event.kind] += 1
        if len(self._events) < self._keep:
            self._events.append(event)

    def __len__(self) -> int:
        return len(self._events)

    @overload
    def __getitem__(self, i: int) -> SafetyEvent: ...
    @overload
    def __getitem__(self, i: slice) -> Sequence[SafetyEvent]: ...
    def __getitem__(self, i: int | slice) -> SafetyEvent | Sequence[SafetyEvent]:
        return self._events[i]

    def __iter__(self) -> Iterator[SafetyEvent]:
        return iter(self._events)
