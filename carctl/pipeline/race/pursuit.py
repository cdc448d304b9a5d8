"""Tracking the raceline: pure pursuit with a speed-dependent look-ahead, curvature
feed-forward and actuation-delay compensation.

The pose is first carried forward by the delay between the scan and the wheels acting
(servo command delay, slew and the scan's own age) at the commanded speed and steering.
From there the look-ahead point lies l_d = clip(base + gain · v) ahead along the line;
pure pursuit's arc to it, δ = atan(2 L sin α / l_d), is the steering, plus the understeer
the tyres need at the planned lateral acceleration (a small angle per m/s² of lateral
acceleration), plus a Stanley term on the lateral error: pure pursuit aims the heading, and
a car slipping at the limit drifts off a line it seems to point at. The steering is
bounded by the speed-dependent limit of :mod:`carctl.pipeline.physics` at a grip a little
above μ (plus the understeer there), so the controller can correct on a line that already
runs at the friction limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from carctl.messages import FloatArray
from carctl.pipeline import physics
from carctl.pipeline.race import se2
from carctl.pipeline.race.raceline import Raceline

SEARCH_BACK = 40
SEARCH_AHEAD = 200
"""Points around the last nearest point searched for the new one (a lap's search is slow
and may jump to a neighbouring part of the track)."""


@dataclass(frozen=True)
class PursuitGains:
    lookahead_base: float = 0.4  # m
    lookahead_gain: float = 0.18  # s: m of look-ahead per m/s
    lookahead_min: float = 0.5  # m
    lookahead_max: float = 3.0  # m
    delay: float = 0.05  # s from the scan to the wheels acting
    understeer: float = 0.003  # rad per m/s² of lateral acceleration
    lateral_gain: float = 1.5  # 1/s: m/s of steer-back per m of lateral error
    steering_grip: float = 1.5  # share of μ the steering limit allows
    speed_scale: float = 1.0


@dataclass(frozen=True)
class Command:
    steering: float
    speed: float
    index: int  # nearest raceline point to the (predicted) car
    lateral_error: float  # m, left of the line positive
    heading_error: float  # rad
    lookahead: float


class Tracker:
    """Follows one raceline; remembers where on it the car was."""

    def __init__(self, line: Raceline, wheelbase: float) -> None:
        self.line = line
        self.wheelbase = wheelbase
        self._index = -1
        t = np.roll(line.path, -1, axis=0) - np.roll(line.path, 1, axis=0)
        self._heading = np.arctan2(t[:, 1], t[:, 0])

    def reset(self) -> None:
        self._index = -1

    def nearest(self, x: float, y: float) -> int:
        path = self.line.path
        n = len(path)
        if self._index < 0:
            idx = np.arange(n)
        else:
            idx = (self._index + np.arange(-SEARCH_BACK, SEARCH_AHEAD)) % n
        d = path[idx] - np.array([x, y])
        k = int(idx[int(np.argmin(np.einsum("ij,ij->i", d, d)))])
        return k

    def locate(self, x: float, y: float) -> tuple[int, float, float]:
        """Nearest point, lateral offset (m, left +) and the line's heading there."""
        k = self.nearest(x, y)
        h = float(self._heading[k])
        d = np.array([x, y]) - self.line.path[k]
        lateral = float(-math.sin(h) * d[0] + math.cos(h) * d[1])
        return k, lateral, h

    def command(
        self,
        car_pose: FloatArray,
        speed: float,
        steering: float,
        mu: float,
        gains: PursuitGains,
    ) -> Command:
        """Steering and speed for the car (centre of mass) at ``car_pose``."""
        ahead = se2.compose(
            car_pose, se2.odometry_step(speed, steering, self.wheelbase, gains.delay)
        )
        k, lateral, h = self.locate(float(ahead[0]), float(ahead[1]))
        self._index = k
        line = self.line
        n = len(line.path)
        v_plan = float(line.v[k]) * gains.speed_scale
        v = max(speed, 0.5)
        ld = min(
            gains.lookahead_max,
            max(gains.lookahead_min, gains.lookahead_base + gains.lookahead_gain * v),
        )
        j = (k + round(ld / line.ds)) % n
        target = line.path[j]
        c, s = math.cos(ahead[2]), math.sin(ahead[2])
        dx, dy = target[0] - ahead[0], target[1] - ahead[1]
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        dist = max(math.hypot(lx, ly), 1e-3)
        alpha = math.atan2(ly, lx)
        delta = math.atan(2.0 * self.wheelbase * math.sin(alpha) / dist)
        # The tyres' understeer at the lateral acceleration the line asks here.
        kappa = float(line.kappa[(k + j) // 2 if j >= k else k])
        delta += gains.understeer * v * v * kappa
        # Pure pursuit aims the heading, but at the limit the tyres slip and the car drifts
        # off a line it seems to point at: the lateral error itself steers back (Stanley).
        delta += math.atan(-gains.lateral_gain * lateral / v)
        # The kinematic limit plus the understeer the tyres add at that lateral acceleration.
        grip = mu * gains.steering_grip
        bound = (
            physics.steering_limit(v, grip, self.wheelbase) + gains.understeer * grip * physics.G
        )
        delta = max(-bound, min(bound, delta))
        heading_error = se2.wrap(float(ahead[2]) - h)
        return Command(delta, v_plan, k, lateral, heading_error, ld)
