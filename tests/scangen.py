"""Constructed LiDAR scans with known geometry for the driver tests.

A plain beams x segments ray cast: slow for a simulator, exact and obvious for tests.
"""

from __future__ import annotations

import math

import numpy as np

from carctl.messages import FloatArray, Scan

N_BEAMS = 1081
FOV = math.radians(270.0)
MAX_RANGE = 30.0


def polyline(points: list[tuple[float, float]] | FloatArray) -> FloatArray:
    """Segments (x1, y1, x2, y2) joining consecutive points."""
    p = np.asarray(points, dtype=np.float64)
    return np.column_stack((p[:-1], p[1:]))


def arc(cx: float, cy: float, r: float, a0: float, a1: float, n: int = 200) -> FloatArray:
    """Points of a circular arc from angle a0 to a1."""
    t = np.linspace(a0, a1, n)
    return np.column_stack((cx + r * np.cos(t), cy + r * np.sin(t)))


def cast(
    segments: FloatArray,
    *,
    noise: float = 0.0,
    seed: int = 0,
    stamp: float = 0.0,
    n_beams: int = N_BEAMS,
) -> Scan:
    """Ranges from the origin (heading +x) to the nearest segment per beam; inf if none."""
    inc = FOV / (n_beams - 1)
    angles = -FOV / 2.0 + inc * np.arange(n_beams)
    ux, uy = np.cos(angles)[:, None], np.sin(angles)[:, None]
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    px, py = seg[:, 0][None, :], seg[:, 1][None, :]
    ex, ey = (seg[:, 2] - seg[:, 0])[None, :], (seg[:, 3] - seg[:, 1])[None, :]
    denom = ux * ey - uy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (px * ey - py * ex) / denom
        s = (px * uy - py * ux) / denom
    hit = (np.abs(denom) > 1e-12) & (t > 0.0) & (s >= 0.0) & (s <= 1.0)
    t = np.where(hit, t, np.inf)
    ranges = t.min(axis=1)
    if noise > 0.0:
        ranges = ranges + np.random.default_rng(seed).normal(0.0, noise, n_beams)
    ranges = np.where(ranges <= MAX_RANGE, ranges, np.inf)
    return Scan(ranges, -FOV / 2.0, inc, stamp)


def corridor(width: float = 1.4, offset: float = 0.0) -> FloatArray:
    """A straight corridor along +x; the car sits ``offset`` left of its centre."""
    h = width / 2.0
    return np.vstack(
        (
            polyline([(-5.0, h - offset), (80.0, h - offset)]),
            polyline([(-5.0, -h - offset), (80.0, -h - offset)]),
        )
    )


def curve(radius: float, width: float = 1.4, left: bool = True) -> FloatArray:
    """A constant-radius curve; the car on its centre line, heading along it."""
    sign = 1.0 if left else -1.0
    cy = sign * radius
    h = width / 2.0
    a0, a1 = (
        (-math.pi / 2 - 0.6, -math.pi / 2 + 2.5) if left else (math.pi / 2 - 2.5, math.pi / 2 + 0.6)
    )
    inner = arc(0.0, cy, radius - h, a0, a1)
    outer = arc(0.0, cy, radius + h, a0, a1)
    return np.vstack((polyline(inner), polyline(outer)))


def corner90(distance: float = 6.0, width: float = 1.4, left: bool = True) -> FloatArray:
    """A straight that turns 90° at ``distance`` ahead (inner corner at x = distance)."""
    h = width / 2.0
    s = 1.0 if left else -1.0
    inner = [(-5.0, s * h), (distance, s * h), (distance, s * 25.0)]
    outer = [(-5.0, -s * h), (distance + width, -s * h), (distance + width, s * 25.0)]
    return np.vstack((polyline(inner), polyline(outer)))


def single_wall(y: float = 0.8) -> FloatArray:
    """One straight wall at lateral offset ``y`` (positive: on the left)."""
    return polyline([(-5.0, y), (60.0, y)])


def chicane(
    start: float = 3.0, length: float = 3.0, shift: float = -0.6, width: float = 1.4
) -> FloatArray:
    """A straight whose track shifts sideways by ``shift`` (negative: right) between
    ``start`` and ``start + length`` ahead: a right–left chicane for a negative shift."""
    h = width / 2.0
    end = start + length
    left = [(-5.0, h), (start, h), (end, h + shift), (40.0, h + shift)]
    right = [(-5.0, -h), (start, -h), (end, -h + shift), (40.0, -h + shift)]
    return np.vstack((polyline(left), polyline(right)))
