"""Footprint collision: the car's rectangle against wall and obstacle segments.

A uniform grid maps each cell to the segments near it, so a check touches a handful of
segments however long the track is.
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
