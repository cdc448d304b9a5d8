"""Scan to points: the usable field of view and the range filter (WF5 step 1).

Beams behind the car see the car's own mounts and the track already passed; far and invalid
returns carry no wall shape. Dropping them here keeps every later stage simple.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from carctl.messages import FloatArray, Scan


@dataclass(frozen=True)
class Points:
    """Valid returns in the car frame, ordered by beam angle (right to left)."""

    x: FloatArray
    y: FloatArray
    angles: FloatArray
    ranges: FloatArray

    @property
    def size(self) -> int:
        return int(self.x.shape[0])

    def where(self, keep: npt.NDArray[np.bool_]) -> Points:
        """The returns ``keep`` marks, in their order."""
        return Points(self.x[keep], self.y[keep], self.angles[keep], self.ranges[keep])


def empty_points() -> Points:
    """A point set with no returns, for scans that saw nothing usable."""
    e = np.empty(0, dtype=np.float64)
    return Points(e, e, e, e)


def scan_to_points(scan: Scan, usable_range_deg: float, max_range: float) -> Points:
    """Keep finite returns inside the central ``usable_range_deg`` and within ``max_range``."""
    ranges = np.asarray(scan.ranges, dtype=np.float64)
    if ranges.shape[0] == 0:
        return empty_points()
    angles = scan.angles
    half = math.radians(usable_range_deg) / 2.0
    upper = min(max_range, scan.range_max)
    with np.errstate(invalid="ignore"):
        keep = (np.abs(angles) <= half) & (ranges >= scan.range_min) & (ranges <= upper)
    r = ranges[keep]
    a = angles[keep]
    return Points(r * np.cos(a), r * np.sin(a), a, r)
