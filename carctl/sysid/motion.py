"""The car's motion from its recorded scans, and the recording cut into segments to fit.

No map is needed: every scan is matched against a recent keyframe
(:class:`~carctl.pipeline.scanodometry.ScanOdometry`, every 2nd beam), which gives the
LiDAR's pose to millimetres over the few seconds a segment lasts. A segment is a stretch
of driving with every scan matched, no gap in the commands or the wheel speeds, and the
car moving; the fit rolls the simulator out over each one from its first scan's state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from carctl.messages import FloatArray
from carctl.pipeline.race import se2
from carctl.pipeline.scanodometry import OdometryConfig, ScanOdometry
from carctl.sysid.data import MOVING, DriveLog

SEGMENT = 1.5  # s per segment
LOOKBACK = 0.6  # s of commands before a segment kept for those still in flight
MAX_SCAN_GAP = 0.08  # s between two scans; more is a gap
MAX_TICK_GAP = 0.04  # s between two commands
MAX_VESC_GAP = 0.1  # s between two wheel speeds


@dataclass(frozen=True)
class Motion:
    """The LiDAR's pose at each scan (in the first scan's frame), and which were matched."""

    t: FloatArray
    pose: FloatArray  # (n, 3)
    trusted: np.ndarray


def track_motion(drive: DriveLog, stride: int = 2) -> Motion:
    odo = ScanOdometry(OdometryConfig(stride=stride))
    poses, ok = [], []
    for scan in drive.scans:
        fix = odo.update(scan)
        poses.append(fix.pose)
        ok.append(fix.trusted)
    return Motion(drive.scan_t, np.array(poses), np.array(ok, dtype=bool))


@dataclass(frozen=True)
class Segment:
    """One stretch of driving: what was commanded, what the wheels and the LiDAR saw."""

    drive: int  # index of its recording
    t0: float
    t1: float
    scan_t: FloatArray  # scan times, the first at t0
    lidar: FloatArray  # LiDAR poses relative to the one at t0, (n, 3)
    origin: FloatArray  # the LiDAR pose at t0 in the recording's (first scan's) frame
    events: FloatArray  # scan and tick times in [t0, t1], in order
    cmd_t: FloatArray  # commands issued in [t0 - LOOKBACK, t1]
    cmd_servo: FloatArray
    cmd_erpm: FloatArray  # NaN: a brake command
    cmd_brake: FloatArray
    vesc_t: FloatArray  # wheel speeds measured in (t0, t1]
    vesc_erpm: FloatArray
    vx0: float  # first guesses of the state at t0 (fitted with the rest)
    vy0: float
    r0: float
    mean_speed: float

    @property
    def duration(self) -> float:
        return self.t1 - self.t0


def _velocity(motion: Motion, i: int, mount_x: float) -> tuple[float, float]:
    """Lateral velocity of the centre of mass and yaw rate at scan ``i``, from the poses
    two scans either side (body frame)."""
    n = len(motion.t)
    a, b = max(0, i - 2), min(n - 1, i + 2)
    dt = motion.t[b] - motion.t[a]
    if dt <= 0:
        return 0.0, 0.0
    rel = se2.between(motion.pose[a], motion.pose[b])
    r = float(rel[2]) / dt
    # The LiDAR's sideways velocity in the frame of the pose at i.
    th = float(motion.pose[i, 2] - motion.pose[a, 2])
    vy_lidar = (-rel[0] * math.sin(th) + rel[1] * math.cos(th)) / dt
    return float(vy_lidar - r * mount_x), r


def _gaps_ok(t: FloatArray, lo: float, hi: float, max_gap: float) -> bool:
    inside = t[(t >= lo - max_gap) & (t <= hi + max_gap)]
    if len(inside) < 2 or inside[0] > lo + max_gap or inside[-1] < hi - max_gap:
        return False
    return bool(np.all(np.diff(inside) <= max_gap))


def cut_segments(
    drive: DriveLog, motion: Motion, index: int, mount_x: float, length: float = SEGMENT
) -> list[Segment]:
    """Consecutive segments of ``length`` seconds where the data is complete and the car
    moves (a stretch standing still shows nothing but the brakes holding)."""
    st = motion.t
    n = len(st)
    gain = drive.car.speed_to_erpm_gain
    out: list[Segment] = []
    i = 2
    while i < n - 2:
        j = int(np.searchsorted(st, st[i] + length - 1e-6))
        if j >= n - 2:
            break
        t0, t1 = float(st[i]), float(st[j])
        seg = _segment(drive, motion, index, i, j, t0, t1, gain, mount_x)
        if seg is None:
            i += 4
            continue
        out.append(seg)
        i = j
    return out


def _segment(
    drive: DriveLog,
    motion: Motion,
    index: int,
    i: int,
    j: int,
    t0: float,
    t1: float,
    gain: float,
    mount_x: float,
) -> Segment | None:
    st = motion.t
    if not motion.trusted[max(0, i - 2) : j + 3].all():
        return None
    if not (
        _gaps_ok(st, t0, t1, MAX_SCAN_GAP)
        and _gaps_ok(drive.command_t, t0 - LOOKBACK, t1, MAX_TICK_GAP)
        and _gaps_ok(drive.vesc_t, t0, t1, MAX_VESC_GAP)
    ):
        return None
    vm = (drive.vesc_t > t0) & (drive.vesc_t <= t1)
    speeds = np.abs(drive.vesc_erpm[vm]) / gain
    if len(speeds) == 0 or float(np.mean(speeds)) < MOVING:
        return None
    cm = (drive.command_t >= t0 - LOOKBACK) & (drive.command_t <= t1)
    tick_in = drive.command_t[(drive.command_t >= t0) & (drive.command_t <= t1)]
    events: FloatArray = np.unique(
        np.round(np.concatenate((st[i : j + 1], tick_in)), 9).astype(np.float64)
    )
    base = motion.pose[i]
    rel = np.array([se2.between(base, motion.pose[k]) for k in range(i, j + 1)])
    vy0, r0 = _velocity(motion, i, mount_x)
    vx0 = float(np.interp(t0, drive.vesc_t, drive.vesc_erpm)) / gain
    return Segment(
        drive=index,
        t0=t0,
        t1=t1,
        scan_t=st[i : j + 1].copy(),
        lidar=rel,
        origin=base.copy(),
        events=events,
        cmd_t=drive.command_t[cm],
        cmd_servo=drive.servo[cm],
        cmd_erpm=drive.erpm_cmd[cm],
        cmd_brake=drive.brake_cmd[cm],
        vesc_t=drive.vesc_t[vm],
        vesc_erpm=drive.vesc_erpm[vm],
        vx0=vx0,
        vy0=vy0,
        r0=r0,
        mean_speed=float(np.mean(speeds)),
    )
