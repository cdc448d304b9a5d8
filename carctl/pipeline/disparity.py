"""The disparity extender (docs/algorithms.md#disparity-extender), winner of the 2019
F1/10 race.

Edges in the scan hide free space only as wide as the car, so each edge's far side is
shrunk by half the car width before steering toward the deepest remaining beam.
"""

from __future__ import annotations

import math

import numpy as np

from carctl.config import CarConfig
from carctl.messages import DriveRequest, FloatArray, Scan, SpeedLimit
from carctl.params import LiveParams
from carctl.pipeline.base import VehicleEstimate

G = 9.81


def extend_disparities(
    ranges: FloatArray, angle_increment: float, threshold: float, half_width: float
) -> FloatArray:
    """Overwrite the far side of every range jump with the near range over half a car width.

    Beams on the far side see the obstacle's edge at the near range; a beam at ``k`` steps
    from the edge clears it when the arc ``k * increment * near`` exceeds the half width.
    """
    out = ranges.copy()
    n = out.shape[0]
    if n < 2:
        return out
    diff = np.diff(ranges)
    edges = np.flatnonzero(np.abs(diff) > threshold)
    for i in edges:
        a, b = ranges[i], ranges[i + 1]
        near = min(a, b)
        if near <= 0.0 or not math.isfinite(near):
            continue
        count = math.ceil(half_width / max(near * angle_increment, 1e-6))
        if b > a:  # far side is to the left (higher index)
            stop = min(n, i + 1 + count)
            seg = out[i + 1 : stop]
            np.minimum(seg, near, out=seg)
        else:
            start = max(0, i - count + 1)
            seg = out[start : i + 1]
            np.minimum(seg, near, out=seg)
    return out


class DisparityDriver:
    """Steer to the deepest beam after extending disparities; speed from the free distance."""

    name = "disparity"

    def __init__(self, car: CarConfig) -> None:
        self._car = car

    def reset(self) -> None:
        """Stateless: nothing to forget."""

    def step(self, scan: Scan, params: LiveParams, state: VehicleEstimate) -> DriveRequest:
        p = params.disparity
        mu = params.general.dynamic_friction
        ranges = np.where(np.isfinite(scan.ranges), scan.ranges, scan.range_max)
        ranges = np.clip(ranges, 0.0, scan.range_max)
        angles = scan.angles
        extended = extend_disparities(
            ranges, scan.angle_increment, p.disparity_threshold, p.car_half_width
        )
        front = np.abs(angles) <= math.pi / 2
        if not front.any():
            return DriveRequest(0.0, 0.0, scan.stamp, 0.0, SpeedLimit.NO_FIELD_OF_VIEW)
        idx_front = np.flatnonzero(front)
        best = idx_front[int(np.argmax(extended[idx_front]))]
        target_angle = float(angles[best])
        limit = self._car.max_steering_angle
        steering = max(-limit, min(limit, target_angle))
        # Do not turn into a side that is already too close (the car's flank is not seen
        # by the forward beams).
        left_side = ranges[angles > math.pi / 2]
        right_side = ranges[angles < -math.pi / 2]
        if steering > 0 and left_side.size and left_side.min() < p.side_clearance:
            steering = 0.0
        if steering < 0 and right_side.size and right_side.min() < p.side_clearance:
            steering = 0.0
        ahead = ranges[np.abs(angles) <= math.radians(3.0)]
        free = float(ahead.min()) if ahead.size else 0.0
        speed = p.disparity_min_speed + p.speed_distance_gain * math.sqrt(max(mu, 0.0)) * free
        # Corner speed for the turn the steering implies: v = sqrt(mu g r).
        if abs(steering) > 1e-3:
            radius = self._car.wheelbase / math.tan(abs(steering))
            speed = min(speed, max(p.disparity_min_speed, math.sqrt(mu * G * radius)))
            limited_by = SpeedLimit.STEERING
        else:
            limited_by = SpeedLimit.FREE_DISTANCE
        if speed >= p.disparity_max_speed:
            speed, limited_by = p.disparity_max_speed, SpeedLimit.MAX_SPEED
        return DriveRequest(
            speed=speed,
            steering=steering,
            stamp=scan.stamp,
            speed_limit=speed,
            limited_by=limited_by,
            debug={"target_angle": target_angle, "free_distance": free},
        )
