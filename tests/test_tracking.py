"""Objects in a scan and their tracks: constructed scenes with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from carctl.messages import Scan
from carctl.pipeline.shapes import (
    Detection,
    SegmentConfig,
    complete_box,
    detect_objects,
    fit_rectangle,
)
from carctl.pipeline.tracking import Pose2, Tracker, TrackerConfig
from carctl.sim.lidar import LidarGeometry, RayCaster
from carctl.sim.obstacles import Box

GEOM = LidarGeometry()
CAR = (0.55, 0.30)
# A corridor 3 m wide along x: walls at y = ±1.5 from x = -5 to 40.
WALLS = np.array([[-5.0, 1.5, 40.0, 1.5], [-5.0, -1.5, 40.0, -1.5]])


def scan_of(boxes: list[Box], sensor: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Scan:
    segs = np.vstack([WALLS] + [b.segments() for b in boxes])
    ranges = RayCaster(segs, GEOM).cast(*sensor)
    return Scan(ranges, GEOM.angle_min, GEOM.angle_increment, 0.0)


def test_a_rectangle_fit_recovers_a_box_seen_on_two_faces() -> None:
    box = Box(3.0, 0.4, *CAR, yaw=0.5)
    (det,) = detect_objects(scan_of([box]), SegmentConfig())
    # Two faces seen: the fit's corner and edges are the box's; the centre lies within
    # half the hidden depth of the truth before completion, on it after.
    full = complete_box(det, CAR, heading=0.5)
    assert math.hypot(full.x - box.x, full.y - box.y) < 0.04
    assert abs(((full.yaw - 0.5 + math.pi / 2) % math.pi) - math.pi / 2) < math.radians(6)


def test_a_car_seen_from_behind_is_completed_away_from_the_sensor() -> None:
    box = Box(4.0, 0.0, *CAR, yaw=0.0)  # straight ahead: only its back face is visible
    (det,) = detect_objects(scan_of([box]), SegmentConfig())
    assert det.length == pytest.approx(CAR[1], abs=0.03)  # the face is the car's width
    assert det.x < box.x - 0.2  # the visible face's centre, not the car's
    full = complete_box(det, CAR, heading=0.0)
    assert full.x == pytest.approx(box.x, abs=0.03) and full.y == pytest.approx(0.0, abs=0.03)


def test_walls_are_not_objects_and_a_box_against_the_open_is() -> None:
    assert detect_objects(scan_of([]), SegmentConfig()) == []
    dets = detect_objects(scan_of([Box(5.0, -0.6, 0.5, 0.3, 0.0)]), SegmentConfig())
    assert len(dets) == 1


def test_fit_rectangle_of_an_l_shape() -> None:
    u = np.linspace(0.0, 0.55, 12)
    v = np.linspace(0.0, 0.30, 8)
    x = np.concatenate((u, np.zeros_like(v)))
    y = np.concatenate((np.zeros_like(u), v))
    cx, cy, yaw, length, width = fit_rectangle(x, y)
    assert (cx, cy) == pytest.approx((0.275, 0.15), abs=0.01)
    assert (length, width) == pytest.approx((0.55, 0.30), abs=0.01)
    assert yaw % math.pi == pytest.approx(0.0, abs=0.01)


def _det(x: float, y: float, rng: np.random.Generator | None = None) -> Detection:
    if rng is not None:
        x, y = x + rng.normal(0, 0.03), y + rng.normal(0, 0.03)
    return Detection(x, y, 0.0, *CAR, 20)


def test_constant_velocity_is_tracked_within_half_a_second() -> None:
    rng = np.random.default_rng(1)
    tracker = Tracker()
    ego = Pose2(0.0, 0.0, 0.0)
    for k in range(40):  # 1 s at 40 Hz, target at 3 m/s along x, 0.5 m/s across
        t = k / 40
        tracks = tracker.update([_det(2.0 + 3.0 * t, 0.5 * t, rng)], ego, t)
        if t >= 0.5:
            (tr,) = tracks
            assert math.hypot(tr.vx - 3.0, tr.vy - 0.5) < 0.3
            assert math.hypot(tr.x - (2.0 + 3.0 * t), tr.y - 0.5 * t) < 0.1
            assert tr.moving


def test_the_ego_motion_is_taken_out() -> None:
    """The car itself drives at 4 m/s and turns; a box standing still stays still."""
    tracker = Tracker()
    box = (6.0, 1.0)
    yaw = 0.0
    x = y = 0.0
    for k in range(60):
        t = k / 40
        ego = Pose2(x, y, yaw)
        local = ego.to_local(*box)
        tracks = tracker.update([_det(*local)], ego, t)
        x, y = x + 4.0 / 40 * math.cos(yaw), y + 4.0 / 40 * math.sin(yaw)
        yaw += 0.4 / 40
    (tr,) = tracks
    assert tr.speed < 0.2 and not tr.moving
    assert math.hypot(tr.x - box[0], tr.y - box[1]) < 0.02


def test_a_turning_target_stays_one_track() -> None:
    """1.5 rad/s around a 2 m circle (3 m/s, 4.5 m/s² sideways), fits 3 cm off: from 0.5 s
    after first sight the position reads within 10 cm RMS and the speed within 0.3 m/s."""
    rng = np.random.default_rng(2)
    tracker = Tracker()
    ids = set()
    pos_err: list[float] = []
    speed_err: list[float] = []
    for k in range(80):
        t = k / 40
        a = 1.5 * t
        x, y = 5.0 + 2 * math.sin(a), 2 - 2 * math.cos(a)
        tracks = tracker.update([_det(x, y, rng)], Pose2(0, 0, 0), t)
        ids |= {tr.id for tr in tracks}
        if t >= 0.5:
            (tr,) = tracks
            pos_err.append(math.hypot(tr.x - x, tr.y - y))
            speed_err.append(tr.speed - 3.0)
    assert len(ids) == 1
    assert math.sqrt(np.mean(np.square(pos_err))) < 0.1
    assert math.sqrt(np.mean(np.square(speed_err))) < 0.3


def test_an_occlusion_of_0_3_s_keeps_the_track() -> None:
    tracker = Tracker()
    seen: list[int] = []
    for k in range(60):
        t = k / 40
        hidden = 0.5 <= t < 0.8
        dets = [] if hidden else [_det(2.0 + 2.0 * t, 0.0)]
        tracks = tracker.update(dets, Pose2(0, 0, 0), t)
        if not hidden:
            seen += [tr.id for tr in tracks]
    assert len(set(seen)) == 1
    # Coasting predicted it through the gap.
    assert tracks[0].x == pytest.approx(2.0 + 2.0 * (59 / 40), abs=0.05)


def test_a_lost_track_is_dropped() -> None:
    cfg = TrackerConfig(drop_after=0.4)
    tracker = Tracker(cfg)
    for k in range(10):
        tracker.update([_det(3.0, 0.0)], Pose2(0, 0, 0), k / 40)
    assert tracker.confirmed
    tracker.update([], Pose2(0, 0, 0), 10 / 40 + 0.5)
    assert tracker.tracks == []


def test_two_objects_crossing_keep_their_identities() -> None:
    tracker = Tracker()
    first: dict[int, float] = {}
    for k in range(80):
        t = k / 40
        a = (3.0 + 2.0 * t, -1.0 + 1.0 * t)  # moving up and right
        b = (3.0 + 2.0 * t, 1.0 - 1.0 * t)  # moving down and right: they cross at t = 1
        tracks = tracker.update([_det(*a), _det(*b)], Pose2(0, 0, 0), t)
        for tr in tracks:
            first.setdefault(tr.id, tr.vy)
    # Two tracks all along; each kept its own direction through the crossing.
    assert len(tracks) == 2 and len(first) == 2
    for tr in tracks:
        assert math.copysign(1.0, tr.vy) == math.copysign(1.0, first[tr.id])


def test_a_static_boxs_velocity_is_its_displacement_over_a_baseline() -> None:
    """A box whose fits jitter by 2 cm (the ego motion's scan-to-scan error and faces
    coming into view): the filter's speed wanders; once static for the baseline the
    track's velocity is its displacement over it, well under 0.2 m/s. A box that then
    starts to move gets the filter's velocity back once it reads as moving."""
    rng = np.random.default_rng(3)
    tracker = Tracker()
    cfg = tracker.cfg
    ego = Pose2(0.0, 0.0, 0.0)
    worst_filter = worst_still = 0.0
    for k in range(120):
        t = k / 40
        z = (5.0 + rng.normal(0.0, 0.02), 0.5 + rng.normal(0.0, 0.02))
        (tr,) = tracker.update([_det(*z)], ego, t) or [None]  # type: ignore[list-item]
        if tr is None or t < 1.0:
            continue
        assert tr.still is not None and not tr.moving
        worst_filter = max(worst_filter, tr.speed)
        worst_still = max(worst_still, math.hypot(*tr.velocity(t, cfg.still_baseline)))
    assert worst_still < 0.1 < worst_filter
    # Now it drives off along x at 3 m/s.
    x = 5.0
    for k in range(120, 180):
        t = k / 40
        x += 3.0 / 40
        (tr,) = tracker.update([_det(x, 0.5)], ego, t)
    assert tr.moving and tr.still is None
    assert tr.velocity(t, cfg.still_baseline) == (tr.vx, tr.vy)
    assert tr.vx == pytest.approx(3.0, abs=0.1)
