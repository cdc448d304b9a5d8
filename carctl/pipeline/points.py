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


@dataclass(frozen=True)
class _Fan:
    """What depends only on the beam layout and the field of view: every scan of a sensor
    shares it, so it is computed once (the cosines and sines are those of each angle)."""

    angles: FloatArray
    in_view: npt.NDArray[np.bool_]
    cos: FloatArray
    sin: FloatArray


_FANS: dict[tuple[float, float, int, float], _Fan] = {}


def _fan(scan: Scan, half: float) -> _Fan:
    key = (scan.angle_min, scan.angle_increment, int(scan.ranges.shape[0]), half)
    fan = _FANS.get(key)
    if fan is None:
        if len(_FANS) >= 8:
            _FANS.clear()
        angles = scan.angles
        fan = _FANS[key] = _Fan(angles, np.abs(angles) <= half, np.cos(angles), np.sin(angles))
    return fan


def beam_trig(scan: Scan) -> tuple[FloatArray, FloatArray]:
    """Cosine and sine of every beam's angle, shared by all scans of one beam layout."""
    fan = _fan(scan, math.inf)
    return fan.cos, fan.sin


def scan_to_points(scan: Scan, usable_range_deg: float, max_range: float) -> Points:
    """Keep finite returns inside the central ``usable_range_deg`` and within ``max_range``."""
    ranges = np.asarray(scan.ranges, dtype=np.float64)
    if ranges.shape[0] == 0:
        return empty_points()
    half = math.radians(usable_range_deg) / 2.0
    fan = _fan(scan, half)
    upper = min(max_range, scan.range_max)
    with np.errstate(invalid="ignore"):
        keep = fan.in_view & (ranges >= scan.range_min) & (ranges <= upper)
    r = ranges[keep]
    return Points(r * fan.cos[keep], r * fan.sin[keep], fan.angles[keep], r)
