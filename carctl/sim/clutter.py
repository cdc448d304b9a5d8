"""LiDAR clutter for the simulator: what a real scan has and a ray caster does not.

The seed's car met three kinds of bad returns on real tracks (docs/simulator.md#lidar):
spurious short returns (dust, cables, the beam grazing an edge), dropouts (dark or
oblique surfaces, no echo), and reflective boards that mirror the beam so the measured
range is much longer than the wall. The recognition chain exists to survive them; this
module adds them to a clean simulated scan so tests and laps can show it does.

Deterministic for a given ``numpy.random.Generator``: the same seed, the same clutter.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from carctl.messages import FloatArray

BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class ReflectiveSection:
    """A world-frame wall segment whose returns come back ``extra`` metres too long.

    A beam counts as hitting it when its true end point lies within ``width`` of the
    segment (the ray caster's wall has no thickness, so ``width`` absorbs range noise).
    """

    x1: float
    y1: float
    x2: float
    y2: float
    width: float = 0.1
    extra_min: float = 1.0
    extra_max: float = 6.0

    def hits(self, px: FloatArray, py: FloatArray) -> BoolArray:
        """Mask of world points within ``width`` of the segment."""
        dx, dy = self.x2 - self.x1, self.y2 - self.y1
        length2 = dx * dx + dy * dy
        if length2 <= 0.0:
            t = np.zeros_like(px)
        else:
            t = np.clip(((px - self.x1) * dx + (py - self.y1) * dy) / length2, 0.0, 1.0)
        d = np.hypot(px - (self.x1 + t * dx), py - (self.y1 + t * dy))
        return np.asarray(d <= self.width, dtype=np.bool_)


@dataclass
class Clutter:
    """Spurious returns, dropouts and reflective sections applied to one scan's ranges.

    ``spurious``: share of beams that return a short range, uniform in ``spurious_range``.
    ``dropout``: share of beams that return nothing (``inf``).
    ``reflective``: sections whose hits are lengthened; beyond ``range_max`` they are lost.
    """

    rng: np.random.Generator
    spurious: float = 0.0
    dropout: float = 0.0
    spurious_range: tuple[float, float] = (0.1, 3.0)
    reflective: Sequence[ReflectiveSection] = ()
    range_max: float = 30.0

    def __post_init__(self) -> None:
        for name in ("spurious", "dropout"):
            share = float(getattr(self, name))
            if not 0.0 <= share <= 1.0:
                raise ValueError(f"{name} must be a share in [0, 1], got {share}")
        lo, hi = self.spurious_range
        if not 0.0 <= lo <= hi:
            raise ValueError(f"spurious_range must be 0 <= low <= high, got {lo, hi}")

    def apply(
        self, ranges: FloatArray, angles: FloatArray, pose: tuple[float, float, float]
    ) -> FloatArray:
        """Cluttered copy of ``ranges`` (beam ``angles`` in the sensor frame, sensor ``pose``
        = world x, y, yaw, as ``World.lidar_pose()`` gives it)."""
        out = np.array(ranges, dtype=np.float64, copy=True)
        n = out.shape[0]
        if self.reflective:
            x, y, yaw = pose
            finite = np.isfinite(out)
            r = np.where(finite, out, 0.0)
            heading = angles + yaw
            px = x + r * np.cos(heading)
            py = y + r * np.sin(heading)
            for section in self.reflective:
                hit = finite & section.hits(px, py)
                k = int(hit.sum())
                if k:
                    out[hit] += self.rng.uniform(section.extra_min, section.extra_max, k)
            out[out > self.range_max] = math.inf
        if self.spurious > 0.0:
            short = np.asarray(self.rng.random(n) < self.spurious)
            k = int(short.sum())
            if k:
                lo, hi = self.spurious_range
                out[short] = np.minimum(out[short], self.rng.uniform(lo, hi, k))
        if self.dropout > 0.0:
            out[self.rng.random(n) < self.dropout] = math.inf
        return out
