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
import numpy.typing as npt

from carctl.messages import FloatArray
from carctl.sim import kernels

IntArray = npt.NDArray[np.int64]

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


CELL = 4.0
"""m, edge of the cells the caster keeps its candidate segments for."""


@dataclass(frozen=True)
class _Candidates:
    """The segments that can come within range of a sensor anywhere in one cell."""

    p12: FloatArray  # (2n, 2): first endpoints, then second endpoints
    mid_x: FloatArray
    mid_y: FloatArray
    half: FloatArray

    @property
    def n(self) -> int:
        return len(self.mid_x)


class RayCaster:
    """Nearest-hit ranges of a beam fan against a fixed set of segments.

    A uniform grid of ``CELL`` m cells holds, for each cell the sensor has visited, the
    segments that can come within ``range_max`` of any point in it (built on the first
    visit): a cast touches only those, so its cost follows the walls around the car, not
    the length of the track. Within them the ranges are computed as a plain cast over all
    segments would, operation for operation, so the result is the same to the bit.
    """

    def __init__(
        self,
        segments: FloatArray,
        geometry: LidarGeometry | None = None,
        compiled: bool | None = None,
    ) -> None:
        """``compiled``: use the numba kernel (True), the numpy code (False), or what the
        process asked for with ``CARCTL_KERNELS`` (None, numpy unless it says numba); both
        give the same ranges to the bit."""
        self.geometry = g = geometry or LidarGeometry()
        want = kernels.requested() if compiled is None else compiled
        self._fan = kernels.fan_kernel() if want else None
        if want and self._fan is None:
            raise RuntimeError("the compiled ray-casting kernel needs numba (the fast extra)")
        seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
        self.segments = seg  # as given (zero-length ones are dropped below)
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
        self._cells: dict[tuple[int, int], _Candidates] = {}
        self._cell_reach = g.range_max + CELL / math.sqrt(2.0) + 1e-6

    @property
    def n_segments(self) -> int:
        return len(self._p1)

    def _candidates(self, x: float, y: float) -> _Candidates:
        key = (math.floor(x / CELL), math.floor(y / CELL))
        found = self._cells.get(key)
        if found is None:
            cx, cy = (key[0] + 0.5) * CELL, (key[1] + 0.5) * CELL
            dm = self._mid - np.array([cx, cy])
            # A segment out of reach from the cell's centre by more than the centre's
            # distance to the cell's corners is out of reach from everywhere in the cell.
            keep = np.hypot(dm[:, 0], dm[:, 1]) - self._half < self._cell_reach
            mid = self._mid[keep]
            found = _Candidates(
                np.vstack((self._p1[keep], self._p2[keep])),
                mid[:, 0].copy(),
                mid[:, 1].copy(),
                self._half[keep],
            )
            self._cells[key] = found
        return found

    def cast(self, x: float, y: float, yaw: float) -> FloatArray:
        """Exact ranges (no noise) from a sensor at (x, y) facing ``yaw``; ``inf`` = no hit."""
        g = self.geometry
        ranges = np.full(self._n, np.inf)
        cand = self._candidates(x, y)
        # Cull the candidates that cannot come within range from here.
        reach = np.hypot(cand.mid_x - x, cand.mid_y - y) - cand.half
        near = reach < g.range_max
        m = int(np.count_nonzero(near))
        if m == 0:
            return ranges
        c, s = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, -s], [s, c]])  # world offsets @ rot = sensor-frame coordinates
        # Both endpoints in one product: its rows do not depend on each other, so each is
        # what a product of that row alone gives.
        if self._fan is not None:
            ab = (cand.p12 - np.array([x, y])) @ rot
            ang = np.arctan2(ab[:, 1], ab[:, 0])
            return self._fan(
                ab,
                ang,
                near,
                g.angle_min,
                g.angle_increment,
                g.steps_per_rev,
                self._n,
                self._cos,
                self._sin,
                g.range_min,
                g.range_max,
            )
        p12 = cand.p12 if m == cand.n else cand.p12[np.concatenate((near, near))]
        ab = (p12 - np.array([x, y])) @ rot
        ang = np.arctan2(ab[:, 1], ab[:, 0])
        ang_a = ang[:m]
        span = ang[m:] - ang_a
        span += math.pi
        span %= TWO_PI
        span -= math.pi
        # The beams each segment spans, lo and hi side by side: [k_lo, k_hi], where k may
        # lie a revolution below or above the beam indices (the fan's wrap at the back).
        edges = np.empty(2 * m)
        np.minimum(span, 0.0, out=edges[:m])
        np.maximum(span, 0.0, out=edges[m:])
        edges[:m] += ang_a
        edges[m:] += ang_a
        edges -= g.angle_min
        edges /= g.angle_increment
        np.ceil(edges[:m], out=edges[:m])
        np.floor(edges[m:], out=edges[m:])
        k_edges = edges.astype(np.int64)
        starts, counts = self._visible_runs(k_edges[:m], k_edges[m:])
        total = int(counts.sum())
        if total == 0:
            return ranges
        run_seg = np.arange(3 * m) % m
        seg_of = np.repeat(run_seg, counts)
        offsets = np.cumsum(counts)
        offsets -= counts
        offsets -= starts
        k = np.arange(total)
        k -= np.repeat(offsets, counts)
        ax, ay = ab[:m, 0], ab[:m, 1]
        ex = ab[m:, 0] - ax
        ey = ab[m:, 1] - ay
        num = ax * ey - ay * ex
        denom = self._cos[k] * ey[seg_of] - self._sin[k] * ex[seg_of]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = num[seg_of] / denom
        t[~(t > 0.0)] = np.inf
        np.minimum.at(ranges, k, t)
        ranges[(ranges > g.range_max) | (ranges < g.range_min)] = np.inf
        return ranges

    def _visible_runs(self, k_lo: IntArray, k_hi: IntArray) -> tuple[IntArray, IntArray]:
        """Each segment's beam interval shifted by -1, 0 and +1 revolution and clipped to
        the fan's beams: the three runs' first beams and lengths (0 for an empty run), in
        that order of shifts, so a run's segment is its index modulo the segment count."""
        rev, last = self.geometry.steps_per_rev, self._n - 1
        lo = np.concatenate((k_lo - rev, k_lo, k_lo + rev))
        hi = np.concatenate((k_hi - rev, k_hi, k_hi + rev))
        np.maximum(lo, 0, out=lo)
        np.minimum(hi, last, out=hi)
        hi -= lo
        hi += 1
        np.maximum(hi, 0, out=hi)
        return lo, hi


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
