"""Safety events: the moments the safety layer stepped in, as an append-only log.

Telemetry says what the car does every 50 ms; an event says once that something happened
(a fault latched, the emergency stop braked, the battery ran low, a held dead-man went
silent), so the HUD can list it and the operator can see after the fact why the car
stopped. :class:`SafetyWatch` derives them from the supervisor's state after each control
tick, edge-triggered: a fault that stays for a second is one event, not a hundred (its
text changes as it ages — "scan 100 ms old", "110 ms" — so the edge is "no fault" to
"a fault", not a change of text).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import overload

from carctl.safety.supervisor import Decision, Supervisor


class SafetyEventKind(StrEnum):
    FAULT = "fault"  # a fault latched the car (stale LiDAR, lost VESC, pipeline error, ...)
    ESTOP = "estop"  # the emergency stop braked for an object in the car's path
    BATTERY_LOW = "battery_low"  # the battery reached its warning level (a warning only)
    BATTERY_CUTOFF = "battery_cutoff"  # … or its cut-off: autonomous driving refused
    DEADMAN_LOST = "deadman_lost"  # a held dead-man went silent without being let go


@dataclass(frozen=True, slots=True)
class SafetyEvent:
    time: float  # the runtime clock's reading (s)
    kind: SafetyEventKind
    reason: str

    @property
    def trips(self) -> bool:
        """The safety layer stopped the car (everything but a low-battery warning): what a
        simulated run counts as ``safety_trips``."""
        return self.kind is not SafetyEventKind.BATTERY_LOW


class SafetyEventLog(Sequence[SafetyEvent]):
    """Append-only: readers remember how many they have seen and read only what is newer.

    At most ``limit`` events are kept; older ones are forgotten, but indices keep counting
    (``log[i]`` is the i-th event ever), so a reader never sees one twice or skips one it
    could still read. :attr:`first` is the index of the oldest event kept.
    """

    def __init__(self, limit: int = 1000) -> None:
        self.limit = limit
        self._events: list[SafetyEvent] = []
        self.first = 0

    def append(self, event: SafetyEvent) -> None:
        self._events.append(event)
        if len(self._events) > 2 * self.limit:  # trim in batches: O(1) per append on average
            drop = len(self._events) - self.limit
            del self._events[:drop]
            self.first += drop

    def __len__(self) -> int:
        return self.first + len(self._events)

    @overload
    def __getitem__(self, index: int) -> SafetyEvent: ...

    @overload
    def __getitem__(self, index: slice) -> Sequence[SafetyEvent]: ...

    def __getitem__(self, index: int | slice) -> SafetyEvent | Sequence[SafetyEvent]:
        if isinstance(index, slice):
            start, stop, step = index.indices(len(self))
            return [self[i] for i in range(max(start, self.first), stop, step)]
        if index < 0:
            index += len(self)
        if not self.first <= index < len(self):
            raise IndexError(f"event {index} is not kept (kept: {self.first}..{len(self) - 1})")
        return self._events[index - self.first]

    def __iter__(self) -> Iterator[SafetyEvent]:
        return iter(list(self._events))

    def since(self, seen: int) -> list[SafetyEvent]:
        """The events after the first ``seen`` (those already forgotten are skipped)."""
        return self._events[max(0, seen - self.first) :]


class SafetyWatch:
    """Turns the supervisor's state after each tick into events on the rising edge."""

    def __init__(self, log: SafetyEventLog | None = None) -> None:
        self.log = log if log is not None else SafetyEventLog()
        self._faulted = False
        self._estop = False
        self._battery = ""
        self._hud_held = False

    def observe(self, now: float, supervisor: Supervisor, decision: Decision) -> None:
        """Call once per control tick, after ``supervisor.step`` returned ``decision``."""
        battery = supervisor.battery
        level = "cut-off" if battery.cutoff else "low" if battery.warning else ""
        cut_off_now = level == "cut-off" and self._battery != "cut-off"
        if level and level != self._battery:
            kind = SafetyEventKind.BATTERY_CUTOFF if cut_off_now else SafetyEventKind.BATTERY_LOW
            self._add(now, kind, battery.state)
        self._battery = level
        # The cut-off also latches as a fault this tick; the battery event says it already.
        self._faults(now, supervisor, decision, quiet=cut_off_now)
        estop = supervisor.estop.active
        if estop and not self._estop:
            self._add(now, SafetyEventKind.ESTOP, supervisor.estop.state)
        self._estop = estop
        self._heartbeat(now, supervisor)

    def _faults(
        self, now: float, supervisor: Supervisor, decision: Decision, *, quiet: bool
    ) -> None:
        faulted = bool(decision.faults)
        fault = decision.faults[0] if faulted else ""
        if faulted and not self._faulted and not quiet:
            lost = supervisor.deadman.gamepad_lost
            kind = SafetyEventKind.DEADMAN_LOST if lost else SafetyEventKind.FAULT
            self._add(now, kind, fault)
        self._faulted = faulted

    def _heartbeat(self, now: float, supervisor: Supervisor) -> None:
        """The HUD's hold-to-drive expired: the browser or the Wi-Fi went silent while
        held (a let-go clears the owner; an expiry leaves it)."""
        dm = supervisor.deadman
        hud_held = dm.held and dm.source == "hud"
        beats = supervisor.heartbeat
        if self._hud_held and not hud_held and beats.owner is not None and not beats.held(now):
            reason = f"HUD hold-to-drive of {beats.owner} silent for {beats.age(now):.2f} s"
            self._add(now, SafetyEventKind.DEADMAN_LOST, reason)
        self._hud_held = hud_held

    def _add(self, now: float, kind: SafetyEventKind, reason: str) -> None:
        self.log.append(SafetyEvent(now, kind, reason))
