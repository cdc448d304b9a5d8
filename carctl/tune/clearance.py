"""How close the car's footprint came to a wall: the margin a fast tune must keep.

The simulator only says whether the footprint touched a segment. A tune that scrapes past
every apex by a centimetre is a crash on the car, so the objective also needs the distance.
:class:`WallDistance` indexes the static segments once (a k-d tree over their midpoints)
and answers the exact rectangle-to-segment distance for the segments within reach; it
reads only the world's segment array, whatever the simulator uses for its own collisions.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from carctl.messages import FloatArray

REACH = 1.0
"""Distances beyond this (m) are reported as ``REACH``: far enough for any margin."""


def _point_segment(px: FloatArray, py: FloatArray, seg: FloatArray) -> FloatArray:
    """Distance of each point (P,) to each segment (S, 4) -> (P, S)."""
    x1, y1, x2, y2 = (seg[:, i][None, :] for i in range(4))
    dx, dy = x2 - x1, y2 - y1
    length2 = np.maximum(dx * dx + dy * dy, 1e-18)
    t = np.clip(((px[:, None] - x1) * dx + (py[:, None] - y1) * dy) / length2, 0.0, 1.0)
    out: FloatArray = np.hypot(px[:, None] - (x1 + t * dx), py[:, None] - (y1 + t * dy))
    return out


def rectangle_distance(
    segments: FloatArray, x: float, y: float, yaw: float, half_length: float, half_width: float
) -> float:
    """Least distance between the oriented rectangle and the segments (0 if they touch).

    For a convex polygon and a segment that do not intersect, the closest pair has a
    corner of one on the other: the rectangle's 4 corners against each segment, and each
    segment's 2 ends against the rectangle. A segment crossing the rectangle with both ends
    outside is a crash, which the simulator reports first.
    """
    if len(segments) == 0:
        return math.inf
    c, s = math.cos(yaw), math.sin(yaw)
    # Segment ends in the car frame, where the rectangle is axis-aligned.
    ex = segments[:, [0, 2]] - x
    ey = segments[:, [1, 3]] - y
    lx = ex * c + ey * s
    ly = -ex * s + ey * c
    ends = np.hypot(
        np.maximum(np.abs(lx) - half_length, 0.0), np.maximum(np.abs(ly) - half_width, 0.0)
    )
    local = np.column_stack((lx[:, 0], ly[:, 0], lx[:, 1], ly[:, 1]))
    cx = np.array([half_length, half_length, -half_length, -half_length])
    cy = np.array([half_width, -half_width, half_width, -half_width])
    corners = _point_segment(cx, cy, local)
    return float(min(ends.min(), corners.min()))


class WallDistance:
    """Footprint-to-wall distance on one world's static segments."""

    def __init__(self, segments: FloatArray, half_length: float, half_width: float) -> None:
        seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
        self.segments = seg
        mid = (seg[:, :2] + seg[:, 2:]) / 2.0
        self._tree = cKDTree(mid)
        half_seg = float(np.max(np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]))) / 2.0
        # Any point of a segment lies within half its length of its midpoint, so every
        # segment closer than REACH to the footprint has its midpoint within this radius.
        self._radius = REACH + math.hypot(half_length, half_width) + half_seg
        self.half_length = half_length
        self.half_width = half_width

    def at(self, x: float, y: float, yaw: float) -> float:
        idx = self._tree.query_ball_point((x, y), self._radius)
        if not idx:
            return REACH
        d = rectangle_distance(self.segments[idx], x, y, yaw, self.half_length, self.half_width)
        return min(d, REACH)
