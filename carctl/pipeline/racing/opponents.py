"""The other cars (and boxes) around ours, as tracks in the car's frame, once per scan.

Objects in the scan (:mod:`carctl.pipeline.shapes`: short segments in front of what lies
behind them, each fitted with a rectangle and grown to a car's size away from the sensor)
are tracked in a fixed frame (:mod:`carctl.pipeline.tracking`); the frame is the map's
when the driver has one, else the one the car's own motion defines
(:mod:`carctl.pipeline.racing.egomotion`). What the behaviour gets back is each confirmed
track in the car's frame now: position, velocity over the ground in the car's axes, size,
and whether it moves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from carctl.config import CarConfig
from carctl.messages import Scan
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.racing.egomotion import EgoMotion
from carctl.pipeline.shapes import Detection, SegmentConfig, complete_box, detect_objects
from carctl.pipeline.tracking import Pose2, Track, Tracker, TrackerConfig

HINT_RADIUS = 1.0  # m: a detection this near a moving track takes its heading as a hint
HINT_SPEED = 1.5  # m/s: … when that track moves at least this fast
SIZE_SLACK = 0.05  # m a side seen may exceed the car's without ruling an axis out


@dataclass(frozen=True)
class Seen:
    """One confirmed track in the car frame at the scan (x forward, y left, from the
    centre of mass): position, ground velocity in the car's axes, size, heading of its
    body, whether it moves, how long it has been tracked, and its acceleration."""

    id: int
    x: float
    y: float
    vx: float
    vy: float
    length: float
    width: float
    yaw: float
    moving: bool
    age: float
    ax: float = 0.0  # ground acceleration in the car's axes, m/s²
    ay: float = 0.0

    @property
    def speed(self) -> float:
        return math.hypot(self.vx, self.vy)

    def as_dict(self) -> dict[str, float | int | bool]:
        """For the HUD (rounded: it is drawn, not computed with)."""
        return {
            "id": self.id,
            "x": round(self.x, 3),
            "y": round(self.y, 3),
            "vx": round(self.vx, 3),
            "vy": round(self.vy, 3),
            "length": round(self.length, 3),
            "width": round(self.width, 3),
            "yaw": round(self.yaw, 3),
            "moving": self.moving,
        }


class OpponentTracker:
    """Detections → tracks, with the ego pose from :class:`EgoMotion` (or one given)."""

    def __init__(
        self,
        car: CarConfig,
        mount_x: float,
        segments: SegmentConfig | None = None,
        tracking: TrackerConfig | None = None,
    ) -> None:
        self.car = car
        self.mount_x = mount_x
        self.segments = segments or SegmentConfig()
        self.tracker = Tracker(tracking)
        self.ego = EgoMotion(car.wheelbase, mount_x)
        self.pose = Pose2(0.0, 0.0, 0.0)
        self.detections: list[Detection] = []

    def reset(self) -> None:
        self.tracker.reset()
        self.ego.reset()
        self.pose = Pose2(0.0, 0.0, 0.0)

    def update(self, scan: Scan, est: VehicleEstimate, pose: Pose2 | None = None) -> list[Seen]:
        """One scan. ``pose``: the car's pose in a map frame when the driver knows it;
        otherwise the car's own motion is integrated."""
        self.pose = pose if pose is not None else self.ego.update(scan, est)
        raw = detect_objects(scan, self.segments, self.mount_x)
        size = (self.car.length, self.car.width)
        sensor = (self.mount_x, 0.0)
        self.detections = [complete_box(d, size, sensor, self._hint(d)) for d in raw]
        tracks = self.tracker.update(self.detections, self.pose, scan.stamp)
        return [self._seen(t, scan.stamp) for t in tracks]

    def moving_beams(self) -> list[tuple[int, int]]:
        """The beams of this scan's returns from tracks that move (first, last + 1)."""
        dets = self.detections
        return [
            (dets[t.detection].first, dets[t.detection].last)
            for t in self.tracker.tracks
            if t.moving and t.confirmed and 0 <= t.detection < len(dets)
        ]

    def _hint(self, det: Detection) -> float:
        """The heading of a detection's body, in the car frame, for completing it.

        Of the rectangle's two axes, the one the car's length can lie along given the
        sides seen (neither longer than the car's, with a few centimetres to spare);
        where both can (one short face, a small L), the one nearer the heading of a track
        near it that clearly moves, else nearer our own: cars and the boxes on a track lie
        along it. (A box's false motion must not turn its box.)"""
        prior = 0.0
        p = self.pose
        for t in self.tracker.tracks:
            if not t.moving or t.speed < HINT_SPEED:
                continue
            lx, ly = p.to_local(t.x, t.y)
            if math.hypot(lx - det.x, ly - det.y) < HINT_RADIUS:
                prior = math.atan2(t.vy, t.vx) - p.yaw
                break
        length, width = self.car.length + SIZE_SLACK, self.car.width + SIZE_SLACK
        along = det.length <= length and det.width <= width  # its length along det.yaw
        across = det.width <= length and det.length <= width  # … or across it
        if along != across:
            return det.yaw if along else det.yaw + math.pi / 2.0
        d = (det.yaw - prior) % math.pi
        return det.yaw if min(d, math.pi - d) <= math.pi / 4.0 else det.yaw + math.pi / 2.0

    def _seen(self, t: Track, now: float) -> Seen:
        p = self.pose
        x, y = p.to_local(t.x, t.y)
        c, s = math.cos(p.yaw), math.sin(p.yaw)
        gx, gy = t.velocity(now, self.tracker.cfg.still_baseline)
        vx, vy = c * gx + s * gy, -s * gx + c * gy
        ax, ay = c * t.ax + s * t.ay, -s * t.ax + c * t.ay
        age = now - t.born
        return Seen(t.id, x, y, vx, vy, t.length, t.width, t.yaw - p.yaw, t.moving, age, ax, ay)
