"""Constructed point sets for the recognition tests: walls, gaps, boxes, noise."""

from __future__ import annotations

import numpy as np

from carctl.messages import FloatArray
from carctl.pipeline.points import Points

STEP = 0.003
"""Point spacing along a wall before the beams sample it."""
BEAM = np.radians(0.25)
"""Angular resolution of the UST-10LX."""


def segment(x1: float, y1: float, x2: float, y2: float, step: float = STEP) -> FloatArray:
    """Evenly spaced points from (x1, y1) to (x2, y2), as an (n, 2) array."""
    n = max(2, int(np.hypot(x2 - x1, y2 - y1) / step) + 1)
    t = np.linspace(0.0, 1.0, n)
    return np.column_stack((x1 + t * (x2 - x1), y1 + t * (y2 - y1)))


def box(x0: float, y0: float, length: float, width: float) -> FloatArray:
    """The outline of an axis-aligned box with lower-left corner (x0, y0)."""
    x1, y1 = x0 + length, y0 + width
    return np.vstack(
        (
            segment(x0, y0, x1, y0),
            segment(x1, y0, x1, y1),
            segment(x1, y1, x0, y1),
            segment(x0, y1, x0, y0),
        )
    )


def points(*parts: FloatArray) -> Points:
    """What a LiDAR at the origin sees of the parts: the nearest point per beam, by angle.

    Keeping one point per 0.25 degree beam models occlusion (no wall behind a box), so the
    scenes look like real scans to the recognition chain.
    """
    xy = np.vstack(parts) if parts else np.empty((0, 2))
    angles = np.arctan2(xy[:, 1], xy[:, 0])
    ranges = np.hypot(xy[:, 0], xy[:, 1])
    beam = np.round(angles / BEAM).astype(np.int64)
    order = np.lexsort((ranges, beam))
    first = np.concatenate(([True], np.diff(beam[order]) != 0)) if order.size else order
    keep = order[first.astype(bool)]
    return Points(xy[keep, 0].copy(), xy[keep, 1].copy(), angles[keep], ranges[keep])


def corridor(half_width: float = 1.0, start: float = -1.0, end: float = 8.0) -> Points:
    """A straight track: walls at y = +-half_width from x = start to x = end."""
    return points(
        segment(start, half_width, end, half_width), segment(start, -half_width, end, -half_width)
    )
