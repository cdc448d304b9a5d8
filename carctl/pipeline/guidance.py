"""What the behaviour layer and a driver tell each other, once per scan.

A driver that can be guided splits its step in two: :meth:`GuidedDriver.plan` perceives
the scan and returns the line it is about to follow (:class:`LineAhead`: its own reference,
the track centre for WF5 or the raceline in race mode, in the car frame, with the room to
each side and the speed it would drive there); :meth:`GuidedDriver.drive` then drives that
line moved sideways by the :class:`Guidance`'s offset, under its speed cap. Unguided, the
two calls are exactly the driver's own step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from carctl.messages import DriveRequest, FloatArray, Scan, SpeedLimit
from carctl.params import LiveParams
from carctl.pipeline.base import VehicleEstimate


@dataclass(frozen=True)
class LineAhead:
    """A driver's reference line from the car onward, in the car frame (x forward, y
    left, from the centre of mass): points, arc length, the free room from each point to
    the left and right walls, and the speed the driver would drive there with the track
    to itself."""

    x: FloatArray
    y: FloatArray
    s: FloatArray
    left: FloatArray
    right: FloatArray
    speed: FloatArray

    @property
    def length(self) -> float:
        return float(self.s[-1]) if self.s.shape[0] else 0.0

    def at(self, s: float) -> int:
        """Index of the point nearest arc length ``s`` (clamped to the line)."""
        k = int(np.searchsorted(self.s, s))
        return max(0, min(self.s.shape[0] - 1, k))

    def tangent(self, k: int) -> tuple[float, float]:
        n = self.x.shape[0]
        if n < 2:
            return 1.0, 0.0
        a, b = (k, k + 1) if k + 1 < n else (k - 1, k)
        dx, dy = float(self.x[b] - self.x[a]), float(self.y[b] - self.y[a])
        norm = math.hypot(dx, dy)
        return (dx / norm, dy / norm) if norm > 1e-9 else (1.0, 0.0)

    def project(self, px: float, py: float) -> tuple[float, float]:
        """Arc length along the line and offset to its left of a point in the car frame
        (before the line's start: measured along its first direction)."""
        if self.x.shape[0] < 2:
            return px, py
        d2 = (self.x - px) ** 2 + (self.y - py) ** 2
        k = int(np.argmin(d2))
        # The segment on the side of the nearest point the point lies on.
        if k == self.x.shape[0] - 1 or (k > 0 and self._behind(k, px, py)):
            k -= 1
        tx, ty = self.tangent(k)
        dx, dy = px - float(self.x[k]), py - float(self.y[k])
        along = dx * tx + dy * ty
        return float(self.s[k]) + along, -dx * ty + dy * tx

    def _behind(self, k: int, px: float, py: float) -> bool:
        tx, ty = self.tangent(k)
        return (px - float(self.x[k])) * tx + (py - float(self.y[k])) * ty < 0.0


@dataclass(frozen=True)
class Guidance:
    """Where the behaviour wants the car: ``offset`` m to the left of the driver's line
    (negative: right), at most ``speed_cap`` m/s; ``reason`` names the binding term."""

    offset: float = 0.0
    speed_cap: float = math.inf
    reason: SpeedLimit = SpeedLimit.NONE


FREE = Guidance()


@runtime_checkable
class GuidedDriver(Protocol):
    """A driver the behaviour layer can move off its line and slow down."""

    name: str

    def reset(self) -> None: ...

    def plan(self, scan: Scan, params: LiveParams, state: VehicleEstimate) -> LineAhead | None:
        """Perceive ``scan``; the line this step would follow (None: the driver has no
        line this scan, e.g. no walls, and :meth:`drive` will not use an offset)."""
        ...

    def drive(self, guidance: Guidance) -> DriveRequest:
        """The request for the scan given to :meth:`plan`, following ``guidance``."""
        ...
