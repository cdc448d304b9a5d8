"""Two cars' rectangles: whether they touch, how far apart they are, and their outlines as
segments for the other cars' LiDARs.

Plain floats, not arrays: a field checks a handful of pairs per physics advance, where
numpy's per-call overhead would cost more than the arithmetic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from carctl.messages import FloatArray

Point = tuple[float, float]


@dataclass(frozen=True)
class Footprint:
    """A car's rectangle: centre, heading, half length and half width."""

    x: float
    y: float
    yaw: float
    half_length: float
    half_width: float

    @property
    def reach(self) -> float:
        """Centre to a corner."""
        return math.hypot(self.half_length, self.half_width)

    def axes(self) -> tuple[Point, Point]:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return (c, s), (-s, c)

    def corners(self) -> list[Point]:
        """Front left, rear left, rear right, front right."""
        (ux, uy), (vx, vy) = self.axes()
        hl, hw = self.half_length, self.half_width
        return [
            (self.x + ux * sl + vx * sw, self.y + uy * sl + vy * sw)
            for sl, sw in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))
        ]

    def contains(self, p: Point) -> bool:
        (ux, uy), (vx, vy) = self.axes()
        dx, dy = p[0] - self.x, p[1] - self.y
        return (
            abs(dx * ux + dy * uy) <= self.half_length and abs(dx * vx + dy * vy) <= self.half_width
        )

    def segments(self) -> FloatArray:
        """The four sides as (x1, y1, x2, y2) rows."""
        k = self.corners()
        return np.array([(*k[i], *k[(i + 1) % 4]) for i in range(4)], dtype=np.float64)


def _extent(fp: Footprint, ax: float, ay: float) -> tuple[float, float]:
    """The interval a rectangle covers along the unit axis (ax, ay)."""
    (ux, uy), (vx, vy) = fp.axes()
    centre = fp.x * ax + fp.y * ay
    r = fp.half_length * abs(ux * ax + uy * ay) + fp.half_width * abs(vx * ax + vy * ay)
    return centre - r, centre + r


def touch(a: Footprint, b: Footprint) -> bool:
    """Whether the rectangles overlap or touch (separating axes: none of the four sides'
    normals separates them)."""
    if math.hypot(a.x - b.x, a.y - b.y) > a.reach + b.reach:
        return False
    for fp in (a, b):
        for ax, ay in fp.axes():
            lo_a, hi_a = _extent(a, ax, ay)
            lo_b, hi_b = _extent(b, ax, ay)
            if hi_a < lo_b or hi_b < lo_a:
                return False
    return True


def _point_segment(p: Point, a: Point, b: Point) -> float:
    ex, ey = b[0] - a[0], b[1] - a[1]
    px, py = p[0] - a[0], p[1] - a[1]
    t = max(0.0, min(1.0, (px * ex + py * ey) / max(ex * ex + ey * ey, 1e-18)))
    return math.hypot(px - t * ex, py - t * ey)


def gap(a: Footprint, b: Footprint) -> float:
    """The shortest distance between the rectangles' outlines (0 when they touch): for two
    convex polygons apart it lies between a corner of one and a side of the other."""
    if touch(a, b):
        return 0.0
    best = math.inf
    for p_fp, q_fp in ((a, b), (b, a)):
        q = q_fp.corners()
        for p in p_fp.corners():
            for i in range(4):
                best = min(best, _point_segment(p, q[i], q[(i + 1) % 4]))
    return best


def contact_point(a: Footprint, b: Footprint) -> Point:
    """Where two touching rectangles meet: the mean of the corners inside the other one,
    or (sides crossing with no corner inside) the midpoint of the centres."""
    inside = [p for p in a.corners() if b.contains(p)] + [p for p in b.corners() if a.contains(p)]
    if not inside:
        return (a.x + b.x) / 2.0, (a.y + b.y) / 2.0
    return sum(p[0] for p in inside) / len(inside), sum(p[1] for p in inside) / len(inside)
