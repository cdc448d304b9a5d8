"""Lap timing: a lap counts when the car crosses the start/finish line in driving
direction after passing every checkpoint in order since its last crossing.

Shortcuts (a checkpoint skipped), reverse laps and wiggling back over a line never count.

The gates are tested only near them: after a test the timer knows how far the nearest
gate is, and until the car has moved that far (summed over its moves) none of its moves
can reach a gate, so they are not tested.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from carctl.sim.track import Gate


def _cross(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


def segment_crosses(
    p: tuple[float, float], q: tuple[float, float], gate: Gate
) -> tuple[int, float]:
    """(+1 forward / -1 backward / 0 none, fraction of p→q where the gate is crossed)."""
    (ax, ay), (bx, by) = gate.p1, gate.p2
    rx, ry = q[0] - p[0], q[1] - p[1]
    sx, sy = bx - ax, by - ay
    denom = _cross(rx, ry, sx, sy)
    if abs(denom) < 1e-15:
        return 0, 0.0
    qpx, qpy = ax - p[0], ay - p[1]
    t = _cross(qpx, qpy, sx, sy) / denom
    u = _cross(qpx, qpy, rx, ry) / denom
    if not (0.0 <= t < 1.0 and 0.0 <= u <= 1.0):
        return 0, 0.0
    along = rx * gate.direction[0] + ry * gate.direction[1]
    return (1 if along > 0 else -1), t


def gate_distance(x: float, y: float, gate: Gate) -> float:
    """Distance from (x, y) to the gate's line segment."""
    (ax, ay), (bx, by) = gate.p1, gate.p2
    dx, dy = bx - ax, by - ay
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 <= 0.0 else ((x - ax) * dx + (y - ay) * dy) / length2
    t = min(1.0, max(0.0, t))
    return math.hypot(x - (ax + t * dx), y - (ay + t * dy))


@dataclass(frozen=True)
class LapEvent:
    number: int
    time: float
    lap_time: float


class LapTimer:
    """Counts laps from successive positions of the car."""

    def __init__(self, gates: list[Gate]) -> None:
        if len(gates) < 2:
            raise ValueError("need a start/finish line and at least one checkpoint")
        self.gates = gates
        self.laps: list[float] = []
        self._next_cp = 1
        self._lap_start: float | None = None
        self._valid = False
        self._last: tuple[float, float, float] | None = None
        self._moved = 0.0  # m moved since the gates were last tested
        self._clear = 0.0  # m from where they were last tested to the nearest gate

    @property
    def lap_started(self) -> bool:
        return self._lap_start is not None

    def current_lap_time(self, now: float) -> float:
        return 0.0 if self._lap_start is None else now - self._lap_start

    def update(self, x: float, y: float, now: float) -> LapEvent | None:
        prev, self._last = self._last, (x, y, now)
        if prev is None:
            return None
        self._moved += math.hypot(x - prev[0], y - prev[1])
        if self._moved < self._clear:
            return None  # every move since the last test stayed closer to it than a gate
        self._moved = 0.0
        # A nanometre less, for the rounding of the crossing test.
        self._clear = min(gate_distance(x, y, g) for g in self.gates) - 1e-9
        event = None
        for idx, gate in enumerate(self.gates):
            d, frac = segment_crosses((prev[0], prev[1]), (x, y), gate)
            if d == 0:
                continue
            if idx == 0:
                event = self._finish(d, prev[2] + frac * (now - prev[2])) or event
            elif d > 0:
                if idx == self._next_cp:
                    self._next_cp += 1
                else:
                    self._valid = False  # skipped or repeated checkpoint: a shortcut
            elif idx == self._next_cp - 1:
                self._next_cp -= 1  # backed over the checkpoint it just passed
        return event

    def _finish(self, direction: int, now: float) -> LapEvent | None:
        if direction < 0:
            self._valid = False
            self._lap_start = None
            return None
        event = None
        if self._lap_start is not None and self._valid and self._next_cp == len(self.gates):
            lap = now - self._lap_start
            self.laps.append(lap)
            event = LapEvent(len(self.laps), now, lap)
        self._lap_start = now
        self._next_cp = 1
        self._valid = True
        return event
