"""The corridor the car sweeps along a steering arc, and how far along it the scan is free.

The emergency stop (:mod:`carctl.safety.estop`) brakes when every arc the car could take is
blocked inside its stopping distance; a driver that races close to the walls (the race
driver) asks the same question of the same scan, so it can slow down before the stop
would have to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from carctl.config import CarConfig
from carctl.messages import FloatArray, Scan
from carctl.pipeline.physics import G, steering_limit

STRAIGHT = 0.02  # rad: a request this small is driving straight on
TIGHTER_ARCS = 6  # arcs tried from straight on to the tyres' limit


def stopping_distance(speed: float, mu: float, margin: float) -> float:
    """v²/(2 μ g) + margin: how far ahead an object must be for the car to stop in time."""
    return speed * speed / (2.0 * max(mu, 1e-3) * G) + margin


@dataclass(frozen=True)
class Sweep:
    """The car's footprint and where its LiDAR sits, with the corridor's side margin."""

    car: CarConfig
    mount_x: float
    side_margin: float

    def nearest_on_arc(self, scan: Scan, steering: float) -> float:
        """Path distance from the front bumper to the closest return inside the corridor."""
        valid = np.isfinite(scan.ranges) & (scan.ranges >= scan.range_min)
        r = np.where(valid, scan.ranges, 0.0)
        x = r * np.cos(scan.angles) + self.mount_x
        y = r * np.sin(scan.angles)
        return self.nearest_point(x[valid], y[valid], steering)

    def nearest_point(self, x: FloatArray, y: FloatArray, steering: float) -> float:
        """The same for points (x forward, y left of the centre of mass)."""
        half = self.car.width / 2.0 + self.side_margin
        curvature = math.tan(steering) / self.car.wheelbase
        if abs(curvature) < 1e-3:
            along, lateral = x, np.abs(y)
        else:
            radius = 1.0 / abs(curvature)
            side = y if curvature > 0 else -y  # mirror right turns onto left ones
            along = np.arctan2(x, radius - side) * radius
            lateral = np.abs(np.hypot(x, side - radius) - radius)
        along = along - self.car.length / 2.0
        inside = (lateral <= half) & (along > 0.0)
        if not np.any(inside):
            return float("inf")
        return float(np.min(along[inside]))

    def free_path(
        self, scan: Scan, speed: float, mu: float, steering: float, reach: float = math.inf
    ) -> float:
        """The longest free path over the arcs from straight on, through the requested one,
        to the tightest the tyres allow on that side: the driver's steering is a momentary
        correction, not a promise to hold one arc for metres. Returns farther than
        ``reach`` are left out (a path that long is free enough for the caller)."""
        valid = np.isfinite(scan.ranges) & (scan.ranges >= scan.range_min)
        if math.isfinite(reach):
            # A return past the reach, plus the car's half length and width, never stands
            # in the corridor nearer than the reach.
            valid &= scan.ranges <= reach + self.car.length + self.car.width + self.mount_x
        r = scan.ranges[valid]
        x = r * np.cos(scan.angles[valid]) + self.mount_x
        y = r * np.sin(scan.angles[valid])
        ahead = x > 0.0
        x, y = x[ahead], y[ahead]
        return self.free_path_points(x, y, speed, mu, steering)

    def free_path_points(
        self, x: FloatArray, y: FloatArray, speed: float, mu: float, steering: float
    ) -> float:
        """:meth:`free_path` for points (x forward, y left of the centre of mass): every
        arc at once."""
        if len(x) == 0:
            return float("inf")
        half = self.car.width / 2.0 + self.side_margin
        curv = np.tan(np.asarray(self.arcs(speed, mu, steering)))[:, None] / self.car.wheelbase
        straight = np.abs(curv) < 1e-3
        radius = 1.0 / np.where(straight, 1.0, np.abs(curv))
        side = np.where(curv > 0, y[None, :], -y[None, :])  # mirror right turns onto left
        along = np.where(straight, x[None, :], np.arctan2(x[None, :], radius - side) * radius)
        lateral = np.where(
            straight, np.abs(y[None, :]), np.abs(np.hypot(x[None, :], side - radius) - radius)
        )
        along = along - self.car.length / 2.0
        inside = (lateral <= half) & (along > 0.0)
        nearest = np.where(inside, along, np.inf).min(axis=1)
        return float(nearest.max())

    def arcs(self, speed: float, mu: float, steering: float) -> list[float]:
        """The steering angles whose arcs are tried."""
        if abs(steering) < STRAIGHT:
            # No side to turn to yet, but even a small angle bends the path: 0.01 rad moves
            # it 0.15 m sideways over 3 m, about half the car's width.
            return [steering, 0.0]
        car = self.car
        limit = min(car.max_steering_angle, steering_limit(speed, mu, car.wheelbase))
        tightest = math.copysign(max(limit, abs(steering)), steering)
        return [steering, *np.linspace(0.0, tightest, TIGHTER_ARCS).tolist()]
