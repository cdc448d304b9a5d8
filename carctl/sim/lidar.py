"""Simulated Hokuyo UST-10LX: vectorised ray casting against wall segments.

Instead of marching every ray, each segment is projected onto the beam circle: the beams
between its endpoint angles are exactly the rays that can hit it, so only those
(segment, beam) pairs are intersected, and the nearest hit per beam wins. Cost grows with
the number of pairs, not beams times segments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from carctl.messages import FloatArray

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class LidarGeometry:
    """Beam layout; the UST-10LX by default (PP: ARES 1440, AMIN 0, AMAX 1080, AFRT 540)."""

    steps_per_rev: int = 1440
    first_step: int = 0
    last_step: int = 1080
    front_step: int = 540
    range_min: float = 0.02
    range_max: float = 30.0

    @property
    def n_beams(self) -> int:
        return self.last_step - self.first_step + 1

    @property
    def angle_increment(self) -> float:
        return TWO_PI / self.steps_per_rev

    @property
    def angle_min(self) -> float:
        return (self.first_step - self.front_step) * self.angle_increment


class RayCaster:
    """Nearest-hit ranges of a beam fan against a fixed set of segments."""

    def __init__(self, segments: FloatArray, geometry: LidarGeometry | None = None) -> None:
        self.geometry = g = geometry or LidarGeometry()
        seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
        length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
        seg = seg[length > 1e-9]
        self._p1 = seg[:, :2].copy()
        self._p2 = seg[:, 2:].copy()
        self._mid = 0.5 * (self._p1 + self._p2)
        self._half = 0.5 * np.hypot(*(self._p2 - self._p1).T)
        k = np.arange(g.steps_per_rev)
        beam_angle = g.angle_min + k * g.angle_increment
        self._cos = np.cos(beam_angle)
        self._sin = np.sin(beam_angle)
        self._n = g.n_beams

    @property
    def n_segments(self) -> int:
        return len(self._p1)

    def cast(self, x: float, y: float, yaw: float) -> FloatArray:
        """Exact ranges (no noise) from a sensor at (x, y) facing ``yaw``; ``inf`` = no hit."""
        g = self.geometry
        origin = np.array([x, y])
        # Cull segments that cannot come within range.
        dm = self._mid - origin
        reach = np.hypot(dm[:, 0], dm[:, 1]) - self._half
        near = np.flatnonzero(reach < g.range_max)
        ranges = np.full(self._n, np.inf)
        if near.size == 0:
            return ranges
        c, s = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, -s], [s, c]])  # world offsets @ rot = sensor-frame coordinates
        a = (self._p1[near] - origin) @ rot
        b = (self._p2[near] - origin) @ rot
        ang_a = np.arctan2(a[:, 1], a[:, 0])
        span = np.arctan2(b[:, 1], b[:, 0]) - ang_a
        span = (span + math.pi) % TWO_PI - math.pi
        lo = ang_a + np.minimum(span, 0.0)
        hi = ang_a + np.maximum(span, 0.0)
        k_lo = np.ceil((lo - g.angle_min) / g.angle_increment).astype(np.int64)
        k_hi = np.floor((hi - g.angle_min) / g.angle_increment).astype(np.int64)
        counts = np.maximum(k_hi - k_lo + 1, 0)
        total = int(counts.sum())
        if total == 0:
            return ranges
        seg_of = np.repeat(np.arange(len(near)), counts)
        offsets = np.cumsum(counts) - counts
        k = np.arange(total) - np.repeat(offsets - k_lo, counts)
        k %= g.steps_per_rev
        visible = k < self._n
        k = k[visible]
        seg_of = seg_of[visible]
        e = b - a
        num = a[:, 0] * e[:, 1] - a[:, 1] * e[:, 0]
        ex = e[seg_of, 0]
        ey = e[seg_of, 1]
        denom = self._cos[k] * ey - self._sin[k] * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = num[seg_of] / denom
        t[~(t > 0.0)] = np.inf
        np.minimum.at(ranges, k, t)
        ranges[(ranges > g.range_max) | (ranges < g.range_min)] = np.inf
        return ranges


class LidarNoise:
    """Gaussian range noise and random dropouts, deterministic for a given generator."""

    def __init__(self, rng: np.random.Generator, sigma: float, dropout: float = 0.0) -> None:
        self._rng = rng
        self.sigma = sigma
        self.dropout = dropout

    def apply(self, ranges: FloatArray, geometry: LidarGeometry) -> FloatArray:
        out = ranges.copy()
        if self.sigma > 0:
            out += self._rng.normal(0.0, self.sigma, out.shape)
        if self.dropout > 0:
            out[self._rng.random(out.shape) < self.dropout] = np.inf
        out[(out > geometry.range_max) | (out < geometry.range_min)] = np.inf
        return out
