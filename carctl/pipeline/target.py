"""Where WF5 aims (docs/algorithms.md#6-predicted-point-and-target): three target methods.

0 aims at the track centre near the predicted point (the seed's choice: smooth steering).
1 aims between the tangents from the car to the wall circles widened by the safety
distance, so the straight line to the target keeps that distance. 2 aims at the farthest
centre point whose straight line from the car keeps the safety distance to every wall
point, found by binary search over candidate distances.
"""

from __future__ import annotations

import math

import numpy as np

from carctl.pipeline.circle import Circle
from carctl.pipeline.curve import CurveDirection, CurveInfo
from carctl.pipeline.points import Points

CANDIDATES = 32
"""Number of candidate distances method 2 searches (binary search: 5 segment checks)."""

MIN_FOLLOW_DISTANCE = 0.5
"""With one wall visible, keep at least this far (m) from it."""


def walls_at(curve: CurveInfo, x: float) -> tuple[Circle, Circle]:
    """The (left, right) circles bounding the track at forward distance ``x``.

    Past the curve entry the outer wall is the upper wall.
    """
    left, right = curve.left, curve.right
    if curve.entry is not None and curve.upper.valid and x > curve.entry[0]:
        if curve.direction is CurveDirection.LEFT:
            right = curve.upper
        else:
            left = curve.upper
    return left, right


def centre_near(left: Circle, right: Circle, px: float, py: float) -> tuple[float, float]:
    """Midpoint of the two circles' points nearest to (px, py); one wall: follow it."""
    if left.valid and right.valid:
        lx, ly = left.closest_point(px, py)
        rx, ry = right.closest_point(px, py)
        return (lx + rx) / 2.0, (ly + ry) / 2.0
    wall = left if left.valid else right
    if not wall.valid:
        return px, py
    wx, wy = wall.closest_point(px, py)
    keep = max(wall.distance(0.0, 0.0), MIN_FOLLOW_DISTANCE)
    dx, dy = px - wx, py - wy
    norm = math.hypot(dx, dy)
    if norm < 1e-9:  # the predicted point lies on the wall: step away from it toward the car
        dx, dy = -wx, -wy
        norm = math.hypot(dx, dy) or 1.0
    return wx + dx / norm * keep, wy + dy / norm * keep


def centre_target(curve: CurveInfo, distance: float) -> tuple[float, float]:
    """Method 0: the track centre next to the predicted point (distance, 0)."""
    left, right = walls_at(curve, distance)
    return centre_near(left, right, distance, 0.0)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def heading_bound(circle: Circle, side: float, safety: float, distance: float) -> float:
    """Extreme heading toward a wall (``side`` +1 left, -1 right) keeping ``safety`` to it.

    Outside the circle (convex wall) the bound is the tangent from the car to the circle
    widened by ``safety``. Inside it (the outer wall of a curve) it is the heading whose ray
    meets the narrowed circle exactly at ``distance``.
    """
    limit = side * math.pi / 2.0
    if not circle.valid:
        return limit
    dc = math.hypot(circle.cx, circle.cy)
    theta = math.atan2(circle.cy, circle.cx)
    if dc > circle.r:
        grown = circle.r + safety
        if dc <= grown:  # already inside the margin: run along the wall
            bound = theta - side * math.pi / 2.0
        else:
            bound = theta - side * math.asin(grown / dc)
    else:
        shrunk = circle.r - safety
        if shrunk <= dc:
            bound = theta + side * math.pi / 2.0
        else:
            k = (distance * distance + dc * dc - shrunk * shrunk) / (2.0 * distance * dc)
            if k <= -1.0:
                return limit
            bound = theta if k >= 1.0 else theta + side * math.acos(k)
    bound = _wrap(bound)
    return max(-math.pi / 2.0, min(math.pi / 2.0, bound))


def tangent_target(curve: CurveInfo, distance: float, safety: float) -> tuple[float, float]:
    """Method 1: at ``distance`` along the heading midway between the two tangent bounds."""
    left, right = walls_at(curve, distance)
    if not (left.valid or right.valid):
        return distance, 0.0
    upper = heading_bound(left, 1.0, safety, distance)
    lower = heading_bound(right, -1.0, safety, distance)
    heading = (upper + lower) / 2.0
    return distance * math.cos(heading), distance * math.sin(heading)


def _segment_clear(tx: float, ty: float, points: Points, safety: float) -> bool:
    """True when no point lies closer than ``safety`` to the segment from the car to (tx, ty)."""
    length2 = tx * tx + ty * ty
    if length2 < 1e-12:
        return True
    t = np.clip((points.x * tx + points.y * ty) / length2, 0.0, 1.0)
    dx = points.x - t * tx
    dy = points.y - t * ty
    return bool(np.min(dx * dx + dy * dy) >= safety * safety)


def _centres(curve: CurveInfo, distances: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Track-centre points next to (d, 0) for every candidate d, vectorised."""
    xs = np.empty_like(distances)
    ys = np.empty_like(distances)
    for past in (False, True):
        entry = curve.entry[0] if curve.entry is not None else math.inf
        sel = (distances > entry) if past else (distances <= entry)
        if not sel.any():
            continue
        left, right = walls_at(curve, math.inf if past else -math.inf)
        d = distances[sel]
        if left.valid and right.valid:
            lx, ly = _closest(left, d)
            rx, ry = _closest(right, d)
            xs[sel], ys[sel] = (lx + rx) / 2.0, (ly + ry) / 2.0
        else:
            pts = [centre_near(left, right, float(v), 0.0) for v in d]
            xs[sel] = [p[0] for p in pts]
            ys[sel] = [p[1] for p in pts]
    return xs, ys


def _closest(c: Circle, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dx = d - c.cx
    dy = np.full_like(d, -c.cy)
    norm = np.maximum(np.hypot(dx, dy), 1e-12)
    return c.cx + dx * (c.r / norm), c.cy + dy * (c.r / norm)


def farthest_target(
    curve: CurveInfo, points: Points, distance: float, safety: float, reach: float
) -> tuple[float, float]:
    """Method 2: the farthest centre point reachable on a clear straight line.

    Falls back to method 0 when even the nearest candidate is blocked.
    """
    if points.size == 0 or reach <= distance:
        return centre_target(curve, distance)
    distances = np.linspace(distance, reach, CANDIDATES)
    xs, ys = _centres(curve, distances)
    if not _segment_clear(float(xs[0]), float(ys[0]), points, safety):
        return centre_target(curve, distance)
    lo, hi = 0, CANDIDATES - 1
    if _segment_clear(float(xs[hi]), float(ys[hi]), points, safety):
        return float(xs[hi]), float(ys[hi])
    while hi - lo > 1:  # invariant: lo clear, hi blocked
        mid = (lo + hi) // 2
        if _segment_clear(float(xs[mid]), float(ys[mid]), points, safety):
            lo = mid
        else:
            hi = mid
    return float(xs[lo]), float(ys[lo])
