"""Emergency stop: an object in the car's corridor inside its stopping distance brakes.

The seed braked for anything within a fixed 0.7 m window ahead, which is too late at 7 m/s
and too eager at walking pace. Here the window is the corridor the car sweeps along its
current steering arc (its width plus a margin each side) out to the distance it needs to
stop, v²/(2 μ g) plus a margin, measured from the front bumper along the arc. A straight
corridor would brake for the outer wall in every curve, and at turn-in the requested arc
still points at it, so the stop fires only if every arc from straight on to the tightest
the tyres allow on the requested side is blocked. The stop holds
until the corridor has been clear for a hold time, so a flickering return cannot make the
car lurch.
"""

from __future__ import annotations

import math

import numpy as np

from carctl.config import CarConfig, SafetyConfig
from carctl.messages import Scan
from carctl.pipeline.physics import G, steering_limit

STRAIGHT = 0.02  # rad: a request this small is driving straight on
TIGHTER_ARCS = 6  # arcs tried from straight on to the tyres' limit


def stopping_distance(speed: float, mu: float, margin: float) -> float:
    """v²/(2 μ g) + margin: how far ahead an object must be for the car to stop in time."""
    return speed * speed / (2.0 * max(mu, 1e-3) * G) + margin


class EmergencyStop:
    def __init__(self, config: SafetyConfig, car: CarConfig, mount_x: float) -> None:
        self.config = config
        self.car = car
        self.mount_x = mount_x
        self.active = False
        self.nearest = float("inf")
        self._last_hit = float("-inf")
        self._scan: Scan | None = None

    def update(
        self, scan: Scan | None, speed: float, mu: float, now: float, steering: float = 0.0
    ) -> bool:
        """``True`` while the car must brake for an object ahead."""
        if not self.config.emergency_stop:
            self.active = False
            return False
        if scan is not None and abs(speed) >= self.config.estop_min_speed and speed > 0:
            reach = stopping_distance(speed, mu, self.config.estop_margin)
            if scan is not self._scan:  # once per scan (40 Hz), not per tick (100 Hz)
                self._scan = scan
                self.nearest = self._free_path(scan, speed, mu, steering)
            if self.nearest < reach:
                self._last_hit = now
        self.active = now - self._last_hit < self.config.estop_hold
        return self.active

    def _nearest_in_corridor(self, scan: Scan, steering: float) -> float:
        """Path distance from the front bumper to the closest return inside the corridor."""
        valid = np.isfinite(scan.ranges) & (scan.ranges >= scan.range_min)
        r = np.where(valid, scan.ranges, 0.0)
        x = r * np.cos(scan.angles) + self.mount_x
        y = r * np.sin(scan.angles)
        half = self.car.width / 2.0 + self.config.estop_side_margin
        curvature = math.tan(steering) / self.car.wheelbase
        if abs(curvature) < 1e-3:
            along, lateral = x, np.abs(y)
        else:
            radius = 1.0 / abs(curvature)
            side = y if curvature > 0 else -y  # mirror right turns onto left ones
            along = np.arctan2(x, radius - side) * radius
            lateral = np.abs(np.hypot(x, side - radius) - radius)
        along = along - self.car.length / 2.0
        inside = valid & (lateral <= half) & (along > 0.0)
        if not np.any(inside):
            return float("inf")
        return float(np.min(along[inside]))

    def _free_path(self, scan: Scan, speed: float, mu: float, steering: float) -> float:
        """The longest free path over the arcs from straight on, through the requested one,
        to the tightest the tyres allow on that side: the driver's steering is a momentary
        correction, not a promise to hold one arc for metres."""
        if abs(steering) < STRAIGHT:
            # No side to turn to yet, but even a small angle bends the path: 0.01 rad moves
            # it 0.15 m sideways over 3 m, about half the car's width.
            return max(self._nearest_in_corridor(scan, a) for a in (steering, 0.0))
        limit = min(self.car.max_steering_angle, steering_limit(speed, mu, self.car.wheelbase))
        tightest = math.copysign(max(limit, abs(steering)), steering)
        arcs = [steering, *np.linspace(0.0, tightest, TIGHTER_ARCS).tolist()]
        return max(self._nearest_in_corridor(scan, float(a)) for a in arcs)

    @property
    def state(self) -> str:
        if not self.config.emergency_stop:
            return "off"
        return f"STOP (object {self.nearest:.2f} m)" if self.active else "clear"
