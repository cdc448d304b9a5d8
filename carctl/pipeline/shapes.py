"""Objects in one scan: short segments that stand in front of what is behind them, and the
rectangle each one is.

A car or a box seen by the LiDAR is a short run of returns with a jump in range at both
ends, where the sensor sees past it to the wall behind. Walls are long runs. The
rectangle fit (the L-shape search: the orientation whose bounding box hugs the points
closest) gives a centre that does not slide as the visible faces change while the car
drives past, which a centroid of the visible points would: that slide reads as motion.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass

import numpy as np

from carctl.messages import FloatArray, Scan

FIT_ANGLES = 18  # orientations tried over 90°: 5° steps
CLOSENESS_FLOOR = 0.01  # m: distances below this count as on the edge (closeness criterion)


@dataclass(frozen=True)
class SegmentConfig:
    """What makes a run of returns an object rather than a wall."""

    jump: float = 0.25  # m of range change between neighbours that starts a new segment
    jump_ratio: float = 0.05  # … or this share of the range, whichever is larger
    min_points: int = 3
    max_extent: float = 0.9  # m: longer runs are walls
    max_range: float = 12.0  # m: farther objects are too sparse to fit
    lone_gap: float = 0.08  # m: an end return farther than this from its neighbour …
    lone_ratio: float = 2.5  # … and than this many times the run's median spacing is dropped


@dataclass(frozen=True)
class Detection:
    """One object in one scan, in the car frame: its rectangle's centre, heading and sides
    as seen (``length`` ≥ ``width``), how many returns it had and the beams they are
    (``first`` up to, not including, ``last``)."""

    x: float
    y: float
    yaw: float
    length: float
    width: float
    points: int
    first: int = 0
    last: int = 0


def _valid(scan: Scan) -> tuple[FloatArray, FloatArray]:
    r = scan.ranges
    ok = np.isfinite(r) & (r >= scan.range_min)
    return np.where(ok, r, np.inf), scan.angles


def segments(scan: Scan, cfg: SegmentConfig) -> list[tuple[int, int]]:
    """Index ranges ``[a, b)`` of runs that occlude what lies beyond both their ends."""
    r, _ = _valid(scan)
    n = len(r)
    finite = np.isfinite(r)
    with np.errstate(invalid="ignore"):  # inf - inf: no echo on both sides, a break
        d = np.abs(np.diff(r))
    limit = np.maximum(cfg.jump, cfg.jump_ratio * np.minimum(r[:-1], r[1:]))
    breaks = np.flatnonzero(~(d <= limit)) + 1  # inf/NaN differences break too
    starts = np.concatenate(([0], breaks))
    ends = np.concatenate((breaks, [n]))
    # In front of both neighbours (or at the edge of the field of view): all runs at once,
    # a scan has hundreds of them.
    padded = np.concatenate(([np.inf], r, [np.inf]))
    first, last = r[starts], r[ends - 1]
    with np.errstate(invalid="ignore"):
        keep = (ends - starts >= cfg.min_points) & finite[starts] & (first <= cfg.max_range)
        keep &= (padded[starts] > first) & (padded[ends + 1] > last)
    return list(zip(starts[keep].tolist(), ends[keep].tolist(), strict=True))


_THETAS = np.linspace(0.0, math.pi / 2, FIT_ANGLES, endpoint=False)
_AXES_U = np.vstack((np.cos(_THETAS), np.sin(_THETAS)))  # (2, angles): each trial's u axis
_AXES_V = np.vstack((-np.sin(_THETAS), np.cos(_THETAS)))  # … and its v axis


def fit_rectangle(x: FloatArray, y: FloatArray) -> tuple[float, float, float, float, float]:
    """The rectangle (cx, cy, yaw, length, width) whose edges the points hug closest.

    For each trial orientation the points are projected on its two axes; the score sums
    the inverse distance of each point to the nearer of its box's edges, so an L of two
    visible faces (or one face) wins at its true orientation. All orientations are scored
    in one pass (a loop over them cost more in numpy calls than in arithmetic).
    """
    pts = np.column_stack((x, y))
    u = pts @ _AXES_U  # (points, angles)
    v = pts @ _AXES_V
    u_lo, u_hi = u.min(axis=0), u.max(axis=0)
    v_lo, v_hi = v.min(axis=0), v.max(axis=0)
    du = np.minimum(u - u_lo, u_hi - u)
    dv = np.minimum(v - v_lo, v_hi - v)
    score = (1.0 / np.maximum(np.minimum(du, dv), CLOSENESS_FLOOR)).sum(axis=0)
    k = int(np.argmax(score))  # the first best, as a loop keeping strict improvements
    theta = float(_THETAS[k])
    c, s = math.cos(theta), math.sin(theta)
    cu, cv = float(u_lo[k] + u_hi[k]) / 2, float(v_lo[k] + v_hi[k]) / 2
    lu, lv = float(u_hi[k] - u_lo[k]), float(v_hi[k] - v_lo[k])
    cx, cy = cu * c - cv * s, cu * s + cv * c
    yaw = theta if lu >= lv else theta + math.pi / 2
    return cx, cy, yaw, max(lu, lv), min(lu, lv)


def _axis_diff(a: float, b: float) -> float:
    """Angle between two undirected axes, 0..pi/2."""
    d = (a - b) % math.pi
    return min(d, math.pi - d)


def complete_box(
    det: Detection,
    size: tuple[float, float],
    sensor: tuple[float, float] = (0.0, 0.0),
    heading: float | None = None,
) -> Detection:
    """The rectangle grown to the object's known ``size`` (length, width) away from the
    ``sensor``: the hidden faces are on the far side, so the centre moves back.

    One visible face cannot tell a car's side from its back; ``heading`` (e.g. its track's
    direction of motion) says which axis is its length. Without it the longer side seen is.
    """
    length, width = size
    yaw = det.yaw
    if heading is not None and _axis_diff(yaw, heading) > math.pi / 4:
        yaw += math.pi / 2  # the seen long side is the car's width
        seen_l, seen_w = det.width, det.length
    else:
        seen_l, seen_w = det.length, det.width
    grow_l, grow_w = max(0.0, length - seen_l), max(0.0, width - seen_w)
    # Two-vectors in plain floats: numpy's per-call cost is most of the work at this size.
    cx, sx = math.cos(yaw), math.sin(yaw)  # the length axis; the width axis is (-sx, cx)
    wx, wy = det.x - sensor[0], det.y - sensor[1]
    norm = max(math.hypot(wx, wy), 1e-6)
    wx, wy = wx / norm, wy / norm
    along = math.copysign(grow_l / 2, wx * cx + wy * sx)
    across = math.copysign(grow_w / 2, -wx * sx + wy * cx)
    x = det.x + cx * along - sx * across
    y = det.y + sx * along + cx * across
    l_out, w_out = max(length, seen_l), max(width, seen_w)
    return Detection(x, y, yaw, l_out, w_out, det.points, det.first, det.last)


def trim_lone_ends(
    x: FloatArray, y: FloatArray, cfg: SegmentConfig
) -> tuple[FloatArray, FloatArray]:
    """The run without a return at either end that lies far from its neighbour: a side
    face seen at a grazing angle gives one such return, and a rectangle fitted through it
    turns a box's back into an L, its centre jumping by half the box from scan to scan."""
    n = x.shape[0]
    if n <= cfg.min_points:
        return x, y
    gaps = np.hypot(np.diff(x), np.diff(y))
    lone = max(cfg.lone_gap, cfg.lone_ratio * statistics.median(gaps.tolist()))
    a, b = 0, n
    if gaps[0] > lone:
        a = 1
    if gaps[-1] > lone and b - a > cfg.min_points:
        b = n - 1
    return x[a:b], y[a:b]


def _surely_too_long(x: FloatArray, y: FloatArray, cfg: SegmentConfig) -> bool:
    """Whether the run is longer than an object however :func:`trim_lone_ends` trims it
    (end to end over every pair of ends it may keep): most runs are walls, and this
    spares them the trimming and the fit."""
    n = x.shape[0]
    if n <= cfg.min_points:
        ends = [(0, n - 1)]
    elif n == cfg.min_points + 1:  # one end at most goes
        ends = [(0, n - 1), (1, n - 1), (0, n - 2)]
    else:
        ends = [(0, n - 1), (1, n - 1), (0, n - 2), (1, n - 2)]
    limit = cfg.max_extent * cfg.max_extent
    xs, ys = x.tolist(), y.tolist()
    return all((xs[b] - xs[a]) ** 2 + (ys[b] - ys[a]) ** 2 > limit for a, b in ends)


def detect_objects(scan: Scan, cfg: SegmentConfig, mount_x: float = 0.0) -> list[Detection]:
    """Every object of the scan as a fitted rectangle in the car frame (LiDAR at
    ``mount_x`` ahead of the centre of mass)."""
    runs = segments(scan, cfg)
    if not runs:
        return []
    r, ang = _valid(scan)
    with np.errstate(invalid="ignore"):  # no echo: inf · 0; such beams are in no run
        xs = r * np.cos(ang) + mount_x
        ys = r * np.sin(ang)
    out: list[Detection] = []
    for a, b in runs:
        x, y = xs[a:b], ys[a:b]
        if _surely_too_long(x, y, cfg):
            continue
        x, y = trim_lone_ends(x, y, cfg)
        if math.hypot(float(x[-1] - x[0]), float(y[-1] - y[0])) > cfg.max_extent:
            continue
        cx, cy, yaw, length, width = fit_rectangle(x, y)
        if length > cfg.max_extent:
            continue
        out.append(Detection(cx, cy, yaw, length, width, b - a, a, b))
    return out
