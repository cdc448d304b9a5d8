"""Closed-polyline helpers shared by track loading, the lap timer, the speed profile and
the race driver's map and raceline."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from carctl.messages import FloatArray


def close_loop(points: FloatArray) -> FloatArray:
    """Drop a repeated last point so a closed polyline is stored once around."""
    if len(points) > 2 and np.allclose(points[0], points[-1]):
        return points[:-1]
    return points


def arc_length(loop: FloatArray) -> FloatArray:
    """Cumulative distance at each vertex of a closed loop, starting at 0."""
    seg = np.linalg.norm(np.roll(loop, -1, axis=0) - loop, axis=1)
    return np.concatenate(([0.0], np.cumsum(seg)[:-1]))


def loop_length(loop: FloatArray) -> float:
    return float(np.linalg.norm(np.roll(loop, -1, axis=0) - loop, axis=1).sum())


def resample_loop(loop: FloatArray, spacing: float) -> FloatArray:
    """Evenly spaced points along a closed loop (linear interpolation)."""
    s = arc_length(loop)
    total = loop_length(loop)
    n = max(8, round(total / spacing))
    targets = np.linspace(0.0, total, n, endpoint=False)
    xs = np.concatenate((s, [total]))
    closed = np.vstack((loop, loop[:1]))
    return np.column_stack(
        (np.interp(targets, xs, closed[:, 0]), np.interp(targets, xs, closed[:, 1]))
    )


def smooth_loop(loop: FloatArray, sigma_points: float) -> FloatArray:
    """Circular Gaussian smoothing of an evenly sampled loop (rounds polygon corners)."""
    if sigma_points <= 0:
        return loop.copy()
    half = int(np.ceil(3 * sigma_points))
    k = np.arange(-half, half + 1, dtype=np.float64)
    w = np.exp(-0.5 * (k / sigma_points) ** 2)
    w /= w.sum()
    n = len(loop)
    idx = (np.arange(n)[:, None] + np.arange(-half, half + 1)[None, :]) % n
    smoothed: FloatArray = np.column_stack((loop[idx, 0] @ w, loop[idx, 1] @ w))
    return smoothed


def tangents(loop: FloatArray) -> FloatArray:
    """Unit tangents by central differences on a closed loop."""
    d = np.roll(loop, -1, axis=0) - np.roll(loop, 1, axis=0)
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    norm[norm == 0] = 1.0
    out: FloatArray = d / norm
    return out


def curvature(loop: FloatArray) -> FloatArray:
    """Signed curvature (left turn positive) of an evenly sampled closed loop."""
    d1 = (np.roll(loop, -1, axis=0) - np.roll(loop, 1, axis=0)) / 2.0
    d2 = np.roll(loop, -1, axis=0) - 2.0 * loop + np.roll(loop, 1, axis=0)
    num = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    den = np.power(np.maximum(np.einsum("ij,ij->i", d1, d1), 1e-18), 1.5)
    out: FloatArray = num / den
    return out


def signed_area(loop: FloatArray) -> float:
    """Shoelace area: positive for counter-clockwise loops."""
    x, y = loop[:, 0], loop[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def polyline_segments(loop: FloatArray, closed: bool = True) -> FloatArray:
    """Segments ``(x1, y1, x2, y2)`` of a polyline."""
    end = np.roll(loop, -1, axis=0) if closed else loop[1:]
    start = loop if closed else loop[:-1]
    return np.hstack((start, end))


def point_segment_distance(points: FloatArray, segments: FloatArray) -> FloatArray:
    """Distance from each point to the nearest of ``segments``, shape (len(points),).

    Chunked so memory stays bounded for long tracks.
    """
    out = np.empty(len(points))
    a = segments[:, :2]
    ab = segments[:, 2:] - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    chunk = max(1, 2_000_000 // max(1, len(segments)))
    for i in range(0, len(points), chunk):
        p = points[i : i + chunk, None, :]
        t = np.clip(np.einsum("psk,sk->ps", p - a[None], ab) / denom, 0.0, 1.0)
        closest = a[None] + t[..., None] * ab[None]
        out[i : i + chunk] = np.sqrt(((p - closest) ** 2).sum(axis=2).min(axis=1))
    return out


def densify(points: FloatArray, spacing: float, closed: bool = True) -> FloatArray:
    """Insert points so no two consecutive ones are farther apart than ``spacing``."""
    segs = polyline_segments(points, closed)
    lengths = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
    counts = np.maximum(1, np.ceil(lengths / spacing).astype(np.int64))
    seg_idx = np.repeat(np.arange(len(segs)), counts)
    starts = np.cumsum(counts) - counts
    frac = (np.arange(counts.sum()) - np.repeat(starts, counts)) / np.repeat(counts, counts)
    a = segs[seg_idx, :2]
    b = segs[seg_idx, 2:]
    out: FloatArray = a + (b - a) * frac[:, None]
    return out


class NearestPolyline:
    """Fast distance queries to a polyline, through a k-d tree over a dense sampling.

    The error is at most ``spacing / 2``, far below anything the simulator resolves.
    """

    def __init__(self, points: FloatArray, spacing: float = 0.01, closed: bool = True) -> None:
        self.samples = densify(points, spacing, closed)
        self._tree = cKDTree(self.samples)

    def distance(self, points: FloatArray) -> FloatArray:
        d, _ = self._tree.query(points)
        out: FloatArray = np.asarray(d, dtype=np.float64)
        return out


def simplify(points: FloatArray, tolerance: float) -> FloatArray:
    """Douglas-Peucker on a closed loop: fewer segments for the ray caster, same shape."""
    n = len(points)
    if n < 5:
        return points
    keep = np.zeros(n, dtype=bool)
    # Split the loop at its first point and the point farthest from it.
    far = int(np.argmax(np.linalg.norm(points - points[0], axis=1)))
    keep[0] = keep[far] = True
    stack = [(0, far), (far, n)]
    closed = np.vstack((points, points[:1]))
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        a, b = closed[i], closed[j]
        ab = b - a
        seg = closed[i + 1 : j]
        length = float(np.hypot(ab[0], ab[1]))
        if length < 1e-12:
            d = np.linalg.norm(seg - a, axis=1)
        else:
            d = np.abs(ab[0] * (seg[:, 1] - a[1]) - ab[1] * (seg[:, 0] - a[0])) / length
        k = int(np.argmax(d))
        if d[k] > tolerance:
            m = i + 1 + k
            keep[m % n] = True
            stack.extend(((i, m), (m, j)))
    out: FloatArray = points[keep]
    return out
