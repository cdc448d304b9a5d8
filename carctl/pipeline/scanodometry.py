"""The LiDAR's motion from its scans alone, where no map exists: scan-to-keyframe matching.

Each scan is matched (point-to-line, :mod:`carctl.pipeline.race.scanmatch`) against the
last keyframe, a recent scan kept as the reference until the car has moved or turned far
enough from it. Matching against a keyframe instead of the previous scan keeps the noise
of many small steps from adding up; the drift is only what each keyframe hand-over adds.
The prior is the last step's motion carried on (constant velocity), not the wheel speed
and the commanded steering, which are wrong exactly when the car slides — and a slide is
what the calibration drive and the grip estimate look for.

Used live by the calibration drive and the grip estimate (every 4th beam, ~1 ms a scan)
and offline by ``carctl sysid`` (every 2nd beam).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from carctl.messages import FloatArray, Scan
from carctl.pipeline.race import se2
from carctl.pipeline.race.scanmatch import CloudReference, Match, align, scan_normals, scan_points


@dataclass(frozen=True)
class OdometryConfig:
    stride: int = 4  # every n-th beam
    max_range: float = 20.0  # m
    keyframe_distance: float = 0.3  # m moved before the scan becomes the new keyframe
    keyframe_turn: float = 0.2  # rad turned before it does
    min_inliers: float = 0.5  # share of points on the keyframe's walls for a trusted match
    max_rms: float = 0.05  # m
    max_step: float = 0.6  # m: a match farther than this from the prior is a mismatch
    normal_gap: float = 0.5  # m: neighbours farther apart give a point no normal


@dataclass(frozen=True)
class OdometryFix:
    """The LiDAR's pose (in the frame of the first scan) at one scan's time."""

    stamp: float
    pose: FloatArray
    trusted: bool
    match: Match | None


class ScanOdometry:
    """Feed every scan in order to :meth:`update`; poses are in the first scan's frame."""

    def __init__(self, config: OdometryConfig | None = None) -> None:
        self.config = config or OdometryConfig()
        self.reset()

    def reset(self) -> None:
        self.pose = se2.pose(0.0, 0.0, 0.0)
        self.last: OdometryFix | None = None
        self.lost = 0  # scans in a row that could not be matched
        self._key_pose = self.pose.copy()
        self._key: CloudReference | None = None
        self._step = se2.pose(0.0, 0.0, 0.0)  # motion of the last scan interval
        self._step_dt = 0.0

    def update(self, scan: Scan) -> OdometryFix:
        cfg = self.config
        points = scan_points(scan, cfg.stride, cfg.max_range)
        if self.last is None or self._key is None:
            self._make_key(points)
            fix = OdometryFix(scan.stamp, self.pose.copy(), True, None)
            self.last = fix
            return fix
        dt = scan.stamp - self.last.stamp
        predicted = se2.compose(self.pose, self._scaled_step(dt))
        prior = se2.between(self._key_pose, predicted)
        m = align(points, self._key, prior)
        jump = float(np.hypot(*(m.pose[:2] - prior[:2])))
        trusted = m.trusted(cfg.min_inliers, cfg.max_rms, 0.0) and jump <= cfg.max_step
        new = se2.compose(self._key_pose, m.pose) if trusted else predicted
        if dt > 0.0:
            self._step = se2.between(self.pose, new)
            self._step_dt = dt
        self.pose = new
        self.lost = 0 if trusted else self.lost + 1
        rel = se2.between(self._key_pose, self.pose)
        if trusted and (
            math.hypot(rel[0], rel[1]) >= cfg.keyframe_distance or abs(rel[2]) >= cfg.keyframe_turn
        ):
            self._make_key(points)
        elif self.lost >= 3:
            self._make_key(points)  # the keyframe no longer fits: start again from here
        fix = OdometryFix(scan.stamp, self.pose.copy(), trusted, m)
        self.last = fix
        return fix

    def _scaled_step(self, dt: float) -> FloatArray:
        if self._step_dt <= 0.0 or dt <= 0.0:
            return se2.pose(0.0, 0.0, 0.0)
        k = dt / self._step_dt
        out: FloatArray = self._step * k
        return out

    def _make_key(self, points: FloatArray) -> None:
        normals, ok = scan_normals(points, self.config.normal_gap)
        self._key = CloudReference(points[ok], normals[ok])
        self._key_pose = self.pose.copy()


class RateWindow:
    """Speed and yaw rate of the LiDAR over the last ``window`` seconds of fixes: the
    average over a window is far steadier than one scan interval's difference."""

    def __init__(self, window: float = 0.25) -> None:
        self.window = window
        self._fixes: list[OdometryFix] = []

    def clear(self) -> None:
        self._fixes.clear()

    def add(self, fix: OdometryFix) -> None:
        if not fix.trusted:
            self._fixes.clear()
            return
        self._fixes.append(fix)
        while self._fixes and fix.stamp - self._fixes[0].stamp > self.window + 1e-9:
            self._fixes.pop(0)

    def rates(self) -> tuple[float, float] | None:
        """(speed along the path, yaw rate) over the window, or None with too little data."""
        if len(self._fixes) < 3:
            return None
        a, b = self._fixes[0], self._fixes[-1]
        dt = b.stamp - a.stamp
        if dt < 0.5 * self.window:
            return None
        path = sum(
            math.hypot(*(q.pose[:2] - p.pose[:2]))
            for p, q in zip(self._fixes, self._fixes[1:], strict=False)
        )
        turn = sum(
            se2.wrap(float(q.pose[2] - p.pose[2]))
            for p, q in zip(self._fixes, self._fixes[1:], strict=False)
        )
        return path / dt, turn / dt
