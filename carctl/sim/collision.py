"""Footprint collision: the car's rectangle against wall and obstacle segments.

A uniform grid maps each cell to the segments near it, so a check touches a handful of
segments however long the track is. Before that, a clearance field (a lower bound of the
distance to the nearest segment, per 10 cm cell) answers most checks on its own: a car
whose centre is farther from every segment than its corners are from its centre touches
none, and the exact test runs only where the bound cannot say so.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from carctl.messages import FloatArray


class SegmentGrid:
    """Segments bucketed by the grid cells their (padded) bounding boxes overlap."""

    def __init__(self, segments: FloatArray, cell: float = 1.0, pad: float = 0.5) -> None:
        self.segments = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
        self.cell = cell
        buckets: dict[tuple[int, int], list[int]] = defaultdict(list)
        for i, (x1, y1, x2, y2) in enumerate(self.segments):
            cx0 = math.floor((min(x1, x2) - pad) / cell)
            cx1 = math.floor((max(x1, x2) + pad) / cell)
            cy0 = math.floor((min(y1, y2) - pad) / cell)
            cy1 = math.floor((max(y1, y2) + pad) / cell)
            for cx in range(cx0, cx1 + 1):
                for cy in range(cy0, cy1 + 1):
                    buckets[(cx, cy)].append(i)
        self._buckets = {k: np.asarray(v, dtype=np.int64) for k, v in buckets.items()}
        self._empty = np.zeros(0, dtype=np.int64)

    def near(self, x: float, y: float) -> FloatArray:
        key = (math.floor(x / self.cell), math.floor(y / self.cell))
        idx = self._buckets.get(key, self._empty)
        out: FloatArray = self.segments[idx]
        return out


def rectangle_hits(
    segments: FloatArray, x: float, y: float, yaw: float, half_length: float, half_width: float
) -> bool:
    """Whether any segment touches the oriented rectangle (Liang-Barsky clipping)."""
    if len(segments) == 0:
        return False
    c, s = math.cos(yaw), math.sin(yaw)
    px = segments[:, [0, 2]] - x
    py = segments[:, [1, 3]] - y
    lx = px * c + py * s  # car frame
    ly = -px * s + py * c
    x0, y0 = lx[:, 0], ly[:, 0]
    dx, dy = lx[:, 1] - x0, ly[:, 1] - y0
    t0 = np.zeros(len(segments))
    t1 = np.ones(len(segments))
    ok = np.ones(len(segments), dtype=bool)
    for p, q in (
        (-dx, x0 + half_length),
        (dx, half_length - x0),
        (-dy, y0 + half_width),
        (dy, half_width - y0),
    ):
        parallel = np.abs(p) < 1e-12
        ok &= ~(parallel & (q < 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(parallel, 0.0, q / np.where(parallel, 1.0, p))
        entering = ~parallel & (p < 0)
        leaving = ~parallel & (p > 0)
        t0 = np.where(entering, np.maximum(t0, r), t0)
        t1 = np.where(leaving, np.minimum(t1, r), t1)
    return bool(np.any(ok & (t0 <= t1)))


FIELD_CELL = 0.1
"""m, edge of the clearance field's cells."""

FIELD_TILE = 32
"""Cells per tile edge: the field is built a tile at a time, where the car goes."""

FIELD_CAP = 1.5
"""m: clearances beyond this are stored as this (no footprint reaches that far)."""


class ClearanceField:
    """Per grid cell, a lower bound of the distance from any point in the cell to the
    nearest segment, capped at ``FIELD_CAP``; tiles of the grid are computed on first use.

    The bound is the exact distance from the cell's centre to the nearest segment, less
    half the cell's diagonal (no point of the cell is farther from its centre) and a
    nanometre for rounding, so it never exceeds the true distance.
    """

    def __init__(self, segments: FloatArray) -> None:
        self._segments = seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
        self._lo = np.minimum(seg[:, :2], seg[:, 2:])
        self._hi = np.maximum(seg[:, :2], seg[:, 2:])
        self._slack = FIELD_CELL * math.sqrt(0.5) + 1e-9
        self._tiles: dict[tuple[int, int], list[list[float]]] = {}

    def lower_bound(self, x: float, y: float) -> float:
        """A distance the nearest segment is at least away from (x, y)."""
        ix, iy = math.floor(x / FIELD_CELL), math.floor(y / FIELD_CELL)
        key = (ix // FIELD_TILE, iy // FIELD_TILE)
        tile = self._tiles.get(key)
        if tile is None:
            tile = self._tiles[key] = self._build(key)
        return tile[ix - key[0] * FIELD_TILE][iy - key[1] * FIELD_TILE]

    def _build(self, key: tuple[int, int]) -> list[list[float]]:
        size = FIELD_TILE * FIELD_CELL
        corner = np.array([key[0] * size, key[1] * size])
        # Only segments whose bounding boxes come within the cap of the tile matter.
        near = np.all((self._hi >= corner - FIELD_CAP) & (self._lo <= corner + size + FIELD_CAP), 1)
        d = np.full((FIELD_TILE, FIELD_TILE), FIELD_CAP)
        if near.any():
            centres = (np.arange(FIELD_TILE) + 0.5) * FIELD_CELL
            gx, gy = np.meshgrid(corner[0] + centres, corner[1] + centres, indexing="ij")
            dist = _nearest_distance(gx.ravel(), gy.ravel(), self._segments[near])
            d = np.minimum(dist, FIELD_CAP).reshape(FIELD_TILE, FIELD_TILE)
        bound: list[list[float]] = (d - self._slack).tolist()
        return bound


def _nearest_distance(px: FloatArray, py: FloatArray, segments: FloatArray) -> FloatArray:
    """Distance from each point to the nearest of ``segments`` (points × segments at once)."""
    ax, ay = segments[:, 0], segments[:, 1]
    abx, aby = segments[:, 2] - ax, segments[:, 3] - ay
    denom = np.maximum(abx * abx + aby * aby, 1e-18)
    dx = px[:, None] - ax
    dy = py[:, None] - ay
    t = np.clip((dx * abx + dy * aby) / denom, 0.0, 1.0)
    dx -= t * abx
    dy -= t * aby
    d2 = dx * dx + dy * dy
    out: FloatArray = np.sqrt(d2.min(axis=1))
    return out


class FootprintChecker:
    """Whether the car's rectangle touches a wall or an obstacle: the clearance field of
    the walls and the obstacles' bounding circles first, the exact test only near one."""

    def __init__(
        self,
        walls: SegmentGrid,
        field: ClearanceField,
        obstacles: list[FloatArray],
        half_length: float,
        half_width: float,
    ) -> None:
        self.walls = walls
        self.field = field
        self.half_length = half_length
        self.half_width = half_width
        self.reach = math.hypot(half_length, half_width)  # centre to a corner
        # Each obstacle as its segments and a circle around them, bucketed by the grid
        # cells the circle (grown by the footprint's reach) overlaps.
        self._obstacles: list[tuple[float, float, float, FloatArray]] = []
        self._buckets: dict[tuple[int, int], list[int]] = defaultdict(list)
        for segs in obstacles:
            arr = np.asarray(segs, dtype=np.float64).reshape(-1, 4)
            pts = arr.reshape(-1, 2)
            cx, cy = (pts.min(axis=0) + pts.max(axis=0)) / 2.0
            r = float(np.hypot(pts[:, 0] - cx, pts[:, 1] - cy).max())
            grow = r + self.reach
            for bx in range(math.floor(cx - grow), math.floor(cx + grow) + 1):
                for by in range(math.floor(cy - grow), math.floor(cy + grow) + 1):
                    self._buckets[(bx, by)].append(len(self._obstacles))
            self._obstacles.append((float(cx), float(cy), r, arr))
        self.exact_checks = 0

    def hits(self, x: float, y: float, yaw: float) -> bool:
        hl, hw = self.half_length, self.half_width
        reach = self.reach
        near_boxes = []
        for i in self._buckets.get((math.floor(x), math.floor(y)), ()):
            cx, cy, r, segs = self._obstacles[i]
            if math.hypot(x - cx, y - cy) <= r + reach:
                near_boxes.append(segs)
        if self.field.lower_bound(x, y) > reach and not near_boxes:
            return False
        self.exact_checks += 1
        if rectangle_hits(self.walls.near(x, y), x, y, yaw, hl, hw):
            return True
        return any(rectangle_hits(segs, x, y, yaw, hl, hw) for segs in near_boxes)
