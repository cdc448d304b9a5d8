"""Wall following 2 (docs/algorithms.md#wall-following-2-wf2): the seed's predecessor, kept to beat.

Two circles from a plain largest-gap split, aim at the centre between them at a
speed-dependent look-ahead, PID on the lateral error, and a heuristic relative speed.
"""

from __future__ import annotations

import numpy as np

from carctl.config import CarConfig
from carctl.messages import DriveRequest, Scan, SpeedLimit
from carctl.params import LiveParams
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.circle import fit_circle
from carctl.pipeline.pid import Pid
from carctl.pipeline.points import Points, scan_to_points
from carctl.pipeline.target import centre_near
from carctl.pipeline.timing import NULL_PROBE, Probe

SUBSAMPLE = 4
"""WF2 fits its circles to every 4th wall point."""

EDGE_SHARE = 0.1
"""Share of the points at each end excluded from the gap search."""

MAX_LASER_RANGE = 30.0

RAMP_PER_S = 0.4
"""Largest rise of the relative speed per second."""

ERROR_DEAD_ZONE = 0.2
ERROR_SLOW_DOWN = 4.0
"""Error term of the relative speed: 1 + 0.2 − 4 |error|, error normalised by the look-ahead."""

BARRIER_SHARE = 0.1
"""The free distance ahead is the farthest forward return among the central 2 × 10 % of the
scan's beams: how far the track goes on, not the nearest wall grazed at the side."""

STEERING_DEAD_ZONE = 0.2
HIGH_SPEED_STEERING = 0.5
"""Above relative speed 0.2 the steering shrinks linearly to half at full relative speed."""


def barrier_distance(scan: Scan, points: Points) -> float:
    """Farthest forward coordinate among the returns of the central beams (WF2's barrier)."""
    half = BARRIER_SHARE * abs(scan.angle_increment) * max(0, len(scan.ranges) - 1)
    ahead = np.abs(points.angles) <= half
    if not ahead.any():
        return 0.0
    return float(points.x[ahead].max())


def map_clamped(value: float, lo: float, hi: float) -> float:
    """Linear map of [lo, hi] onto [0, 1], clamped."""
    if hi <= lo:
        return 1.0 if value >= hi else 0.0
    return max(0.0, min(1.0, (value - lo) / (hi - lo)))


def wf2_split(points: Points) -> int:
    """First left-wall index: the largest gap between neighbouring points, 10 % ends excluded."""
    n = points.size
    if n < 3:
        return n // 2
    gaps = np.hypot(np.diff(points.x), np.diff(points.y))
    skip = int(n * EDGE_SHARE)
    if gaps.shape[0] - 2 * skip <= 0:
        skip = 0
    inner = gaps[skip : gaps.shape[0] - skip]
    return int(np.argmax(inner)) + skip + 1


class Wf2Driver:
    """WF2: centre between two wall circles, relative-speed heuristic."""

    name = "wf2"

    def __init__(self, car: CarConfig) -> None:
        self._car = car
        self._pid = Pid()
        self._relative = 0.0
        self._last_stamp: float | None = None
        self.probe: Probe = NULL_PROBE

    def reset(self) -> None:
        self._pid.reset()
        self._relative = 0.0
        self._last_stamp = None

    def step(self, scan: Scan, params: LiveParams, state: VehicleEstimate) -> DriveRequest:
        p = params.wf2
        probe = self.probe
        points = scan_to_points(scan, p.wf2_usable_laser_range, MAX_LASER_RANGE)
        probe.mark("points")
        k = wf2_split(points)
        probe.mark("walls")
        left = fit_circle(points.x[k::SUBSAMPLE], points.y[k::SUBSAMPLE])
        right = fit_circle(points.x[:k:SUBSAMPLE], points.y[:k:SUBSAMPLE])
        probe.mark("circles")
        if not (left.valid or right.valid):
            self.reset()
            return DriveRequest(0.0, 0.0, scan.stamp, 0.0, SpeedLimit.NO_WALLS)
        look_ahead = p.wf2_corner_cutting + p.wf2_straight_smoothing * self._relative
        tx, ty = centre_near(left, right, look_ahead, 0.0)
        error = ty / look_ahead if look_ahead > 1e-9 else 0.0
        raw = self._pid.step(
            error, scan.stamp, p.wf2_pid_p, p.wf2_pid_i, p.wf2_pid_d, p.wf2_anti_windup
        )
        dt = 0.0 if self._last_stamp is None else max(0.0, scan.stamp - self._last_stamp)
        self._last_stamp = scan.stamp
        terms = {
            SpeedLimit.RADIUS: map_clamped(min(left.r, right.r), 2.0, 30.0),
            SpeedLimit.ERROR: max(0.0, 1.0 + ERROR_DEAD_ZONE - ERROR_SLOW_DOWN * abs(error)),
            SpeedLimit.RAMP: self._relative + RAMP_PER_S * dt,
            SpeedLimit.FREE_DISTANCE: map_clamped(barrier_distance(scan, points), 1.0, 15.0) ** 1.4,
        }
        limited_by = min(terms, key=terms.__getitem__)
        self._relative = max(0.0, min(1.0, terms[limited_by]))
        scale = 1.0 - (1.0 - HIGH_SPEED_STEERING) * map_clamped(
            self._relative, STEERING_DEAD_ZONE, 1.0
        )
        relative_steering = max(-1.0, min(1.0, raw * scale))
        steering = relative_steering * self._car.max_steering_angle
        probe.mark("steering")
        low = min(p.wf2_min_speed, p.wf2_max_speed)
        speed = low + (p.wf2_max_speed - low) * self._relative
        probe.mark("speed")
        return DriveRequest(
            speed,
            steering,
            scan.stamp,
            speed,
            limited_by,
            {
                "left_circle": left.as_dict() if left.valid else None,
                "right_circle": right.as_dict() if right.valid else None,
                "predicted": [look_ahead, 0.0],
                "target": [tx, ty],
                "error": error,
                "relative_speed": self._relative,
            },
        )
