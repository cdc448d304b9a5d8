"""Constructed hairpin tracks: a paperclip, two legs beside a thin divider joined at one
end by a hairpin of a chosen centre radius and at the other by a half circle round the
divider's end.

The hairpin's centre line is two quarter circles of ``radius`` and the straight between
them, around the divider's end. Its walls are that line offset by half the width, so a
hairpin tighter than the car's turning circle still has the room a careful driver uses:
the outer corners are ``radius`` + half the width round, the divider's end is square.
The far end is the turn WF5 first failed on here: a U round a thin divider's round end,
entered from a long leg.
``--track hairpin:R[:W[:DIVIDER[:LEG]]]`` loads one through ``carctl.sim.track.load_track``
(docs/simulator.md#constructed-hairpins).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from carctl.errors import UsageError
from carctl.messages import FloatArray

PREFIX = "hairpin:"
SAMPLE_SPACING = 0.05
"""m between the centre line's points (the track resamples it on its own grid)."""
DEFAULT_WIDTH = 2.2
"""m, the width of the f1tenth tracks, and of the untuned circuit whose hairpin WF5 hit."""


@dataclass(frozen=True)
class HairpinSpec:
    """A hairpin track: the hairpin's centre radius, the width, the divider between the
    legs and the legs' length (m)."""

    radius: float
    width: float = DEFAULT_WIDTH
    divider: float = 0.3
    leg: float = 10.0

    @property
    def separation(self) -> float:
        """Between the legs' centre lines."""
        return self.width + self.divider

    def check(self, source: str) -> None:
        """Refuse a shape that cannot make a track, with the reason."""
        if not 0.5 <= self.width <= 4.0:
            raise UsageError(source, "width", "must be within 0.5–4 m")
        if not 0.1 <= self.radius <= self.separation / 2.0:
            half = self.separation / 2.0
            raise UsageError(source, "radius", f"must be within 0.1–{half:g} m at this width")
        if not 0.05 <= self.divider <= 5.0 or not 1.0 <= self.leg <= 100.0:
            raise UsageError(source, "divider", "divider within 0.05–5 m, leg within 1–100 m")


def hairpin_centerline(spec: HairpinSpec) -> FloatArray:
    """The closed centre line, driven counter-clockwise from the foot of the right leg."""
    r, d = spec.radius, spec.separation
    turtle = _Turtle()
    turtle.straight(spec.leg)
    turtle.arc(r, math.pi / 2.0)
    turtle.straight(d - 2.0 * r)
    turtle.arc(r, math.pi / 2.0)
    turtle.straight(spec.leg)
    turtle.arc(d / 2.0, math.pi)
    return np.asarray(turtle.points)


class _Turtle:
    """A pen that walks straights and arcs, leaving a point every sample spacing."""

    def __init__(self) -> None:
        self.x, self.y, self.heading = 0.0, 0.0, math.pi / 2.0
        self.points: list[tuple[float, float]] = []

    def straight(self, length: float) -> None:
        n = math.ceil(length / SAMPLE_SPACING)
        step = length / n if n else 0.0
        for _ in range(n):
            self.points.append((self.x, self.y))
            self.x += step * math.cos(self.heading)
            self.y += step * math.sin(self.heading)

    def arc(self, radius: float, angle: float) -> None:
        """Turn by ``angle`` on a circle of |radius|; a negative radius turns right."""
        n = max(2, math.ceil(abs(radius) * angle / SAMPLE_SPACING))
        side = 1.0 if radius > 0.0 else -1.0
        cx = self.x - side * abs(radius) * math.sin(self.heading)
        cy = self.y + side * abs(radius) * math.cos(self.heading)
        start = self.heading - side * math.pi / 2.0
        for k in range(n):
            phi = start + side * angle * k / n
            self.points.append((cx + abs(radius) * math.cos(phi), cy + abs(radius) * math.sin(phi)))
        self.heading += side * angle
        phi = self.heading - side * math.pi / 2.0
        self.x, self.y = cx + abs(radius) * math.cos(phi), cy + abs(radius) * math.sin(phi)


def hairpin_widths(spec: HairpinSpec, n: int) -> tuple[FloatArray, FloatArray]:
    """Half the width to each side of each of ``n`` centre-line points."""
    half = np.full(n, spec.width / 2.0)
    return half, half.copy()


def hairpin_name(spec: HairpinSpec) -> str:
    return f"hairpin-r{spec.radius:g}-w{spec.width:g}-d{spec.divider:g}-l{spec.leg:g}"


def parse_hairpin(text: str) -> HairpinSpec:
    """``hairpin:R[:W[:DIVIDER[:LEG]]]`` (centre radius, width, divider, leg length, m)."""
    fields = text.removeprefix(PREFIX).split(":")
    if not 1 <= len(fields) <= 4:
        raise UsageError(text, "", "expected hairpin:RADIUS[:WIDTH[:DIVIDER[:LEG]]] (m)")
    try:
        values = [float(f) for f in fields]
    except ValueError:
        raise UsageError(text, "", "radius, width, divider and leg must be numbers (m)") from None
    if not all(math.isfinite(v) for v in values):
        raise UsageError(text, "", "radius, width, divider and leg must be finite")
    spec = HairpinSpec(*values)
    spec.check(text)
    return spec
