"""Tracking moving objects: a Kalman filter per object, in a fixed frame.

Each scan's detections (car frame) are moved into the frame the ego pose is given in
(the map's, or the car's own motion's), associated with the tracks by Mahalanobis
distance under a χ² gate (optimal assignment, scipy's ``linear_sum_assignment``), and
each track is updated; unmatched detections start tentative tracks that are confirmed
after a few hits, and tracks unseen for a while are dropped. A track's speed over the
ground tells a moving car from a static box (with hysteresis, so a box never flickers
into motion on one noisy fit).

The motion model is constant velocity (white-noise acceleration) or constant
acceleration (white-noise jerk, the default): a racing car brakes at 8 m/s² and turns at
as much sideways, and a constant-velocity filter lags a second behind either. Both axes
follow the same model with the same noise and see the same measurement noise, so their
covariances stay equal: one k × k covariance per track serves x and y, and all tracks are
predicted and corrected in a few array operations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import Enum

import numpy as np
from scipy.optimize import linear_sum_assignment

from carctl.messages import FloatArray
from carctl.pipeline.shapes import Detection

GATE_CHI2_99 = 9.21  # χ² with 2 degrees of freedom, 99 %
UNASSIGNED = 1e9


class MotionModel(Enum):
    VELOCITY = "constant velocity"
    ACCELERATION = "constant acceleration"


@dataclass(frozen=True)
class Pose2:
    """A pose in the tracking frame: position (m) and heading (rad)."""

    x: float
    y: float
    yaw: float

    def to_world(self, x: float, y: float) -> tuple[float, float]:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return self.x + c * x - s * y, self.y + s * x + c * y

    def to_local(self, x: float, y: float) -> tuple[float, float]:
        dx, dy = x - self.x, y - self.y
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return c * dx + s * dy, -s * dx + c * dy


@dataclass(frozen=True)
class TrackerConfig:
    model: MotionModel = MotionModel.ACCELERATION
    accel_std: float = 4.0  # m/s²: the constant-velocity model's white-noise acceleration
    jerk_std: float = 10.0  # m/s³: the constant-acceleration model's white-noise jerk
    accel_time: float = 0.3  # s: … whose acceleration fades with this time constant
    meas_std: float = 0.05  # m of a rectangle centre's noise
    initial_speed_std: float = 4.0  # m/s: a new track's velocity is unknown
    initial_accel_std: float = 6.0  # m/s²: … and so is its acceleration
    gate: float = GATE_CHI2_99
    gate_floor: float = 0.3  # m: a detection this near a track's prediction is always in its gate
    confirm_hits: int = 3
    drop_after: float = 0.4  # s unseen
    moving_above: float = 0.5  # m/s: a track starts moving
    static_below: float = 0.25  # m/s: … and stops
    still_baseline: float = 0.25  # s: a static track's velocity is its displacement over this long
    extent_gain: float = 0.2  # share of a new fit taken into the extent
    max_tracks: int = 24

    @property
    def order(self) -> int:
        """States per axis: position, velocity (and acceleration)."""
        return 3 if self.model is MotionModel.ACCELERATION else 2


@dataclass
class Track:
    """One object in the tracking frame: position, velocity and acceleration over the
    ground (the last 0 with the constant-velocity model), its rectangle and its record."""

    id: int
    born: float
    seen: float
    length: float
    width: float
    yaw: float
    x: float = 0.0
    y: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    ax: float = 0.0
    ay: float = 0.0
    position_std: float = 0.0  # m, one axis
    hits: int = 1
    confirmed: bool = False
    moving: bool = False
    detection: int = -1  # index of the detection it took in the last update (-1: none)
    still: tuple[float, float, float] | None = None  # x, y, time since it has been static

    def velocity(self, now: float, baseline: float) -> tuple[float, float]:
        """Its velocity over the ground: the filter's while it moves; while static, once
        static for ``baseline`` s, its displacement since then over that time. A box's
        filtered velocity carries the ego motion's scan-to-scan error (0.1-0.2 m/s, more
        when a face comes into view); over a longer baseline that error averages out, and
        a car that starts to move turns the track moving within a few scans."""
        if self.moving or self.still is None or now - self.still[2] < baseline:
            return self.vx, self.vy
        x0, y0, t0 = self.still
        dt = now - t0
        return (self.x - x0) / dt, (self.y - y0) / dt

    @property
    def speed(self) -> float:
        return math.hypot(self.vx, self.vy)

    @property
    def heading(self) -> float | None:
        """Direction of motion, once there is motion to tell it."""
        return math.atan2(self.vy, self.vx) if self.moving else None

    def at(self, t: float) -> tuple[float, float]:
        """Where the track predicts the object at time ``t`` at its present velocity (its
        acceleration is left out: extrapolated over a second it would reverse a braking
        car)."""
        dt = t - self.seen
        return self.x + self.vx * dt, self.y + self.vy * dt


def transition(order: int, dt: float, accel_time: float = math.inf) -> FloatArray:
    """One axis's state (position, velocity, acceleration) carried ``dt`` ahead. The
    acceleration fades with ``accel_time`` (Singer's model): a car brakes or turns for a
    while, not for ever, so a track coasting through an occlusion ends up at constant
    velocity instead of reversing."""
    f = np.eye(order)
    f[0, 1] = dt
    if order == 3:
        if math.isfinite(accel_time):
            a = 1.0 / accel_time
            e = math.exp(-a * dt)
            f[0, 2] = (a * dt - 1.0 + e) / (a * a)
            f[1, 2] = (1.0 - e) / a
            f[2, 2] = e
        else:
            f[0, 2] = dt * dt / 2.0
            f[1, 2] = dt
    return f


def process_noise(cfg: TrackerConfig, dt: float) -> FloatArray:
    if cfg.order == 3:
        q = cfg.jerk_std**2
        out: FloatArray = q * np.array(
            [
                [dt**5 / 20.0, dt**4 / 8.0, dt**3 / 6.0],
                [dt**4 / 8.0, dt**3 / 3.0, dt**2 / 2.0],
                [dt**3 / 6.0, dt**2 / 2.0, dt],
            ]
        )
        return out
    q = cfg.accel_std**2
    white: FloatArray = q * np.array([[dt**4 / 4.0, dt**3 / 2.0], [dt**3 / 2.0, dt**2]])
    return white


class Tracker:
    """Feed :meth:`update` once per scan with that scan's detections and the ego pose."""

    def __init__(self, cfg: TrackerConfig | None = None) -> None:
        self.cfg = cfg or TrackerConfig()
        k = self.cfg.order
        self.tracks: list[Track] = []
        self.time: float | None = None
        self._next_id = 1
        self._sx = np.zeros((0, k))  # per track: x, vx (, ax)
        self._sy = np.zeros((0, k))  # per track: y, vy (, ay)
        self._cov = np.zeros((0, k, k))  # per track, shared by both axes

    def reset(self) -> None:
        self.tracks.clear()
        self.time = None
        k = self.cfg.order
        self._sx, self._sy, self._cov = np.zeros((0, k)), np.zeros((0, k)), np.zeros((0, k, k))

    @property
    def confirmed(self) -> list[Track]:
        return [t for t in self.tracks if t.confirmed]

    def _predict(self, dt: float) -> None:
        if dt <= 0.0 or not self.tracks:
            return
        f = transition(self.cfg.order, dt, self.cfg.accel_time)
        self._sx = self._sx @ f.T
        self._sy = self._sy @ f.T
        self._cov = f @ self._cov @ f.T + process_noise(self.cfg, dt)

    def _costs(self, z: FloatArray) -> FloatArray:
        """Squared Mahalanobis distance of every detection from every track (the
        innovation's covariance is s·I, the same s for both axes), UNASSIGNED beyond the
        gate. A track that has converged to centimetres would gate out the next fit of a
        rectangle whose visible faces changed; ``gate_floor`` keeps such a fit its own."""
        cfg = self.cfg
        s = np.maximum(self._cov[:, 0, 0] + cfg.meas_std**2, cfg.gate_floor**2 / cfg.gate)
        dx = z[None, :, 0] - self._sx[:, :1]
        dy = z[None, :, 1] - self._sy[:, :1]
        m = (dx * dx + dy * dy) / s[:, None]
        out: FloatArray = np.where(m <= cfg.gate, m, UNASSIGNED)
        return out

    def _correct(self, rows: list[int], z: FloatArray) -> None:
        """The Kalman update of tracks ``rows`` with the measured positions ``z``."""
        idx = np.asarray(rows, dtype=np.int64)
        cov = self._cov[idx]
        s = cov[:, 0, 0] + self.cfg.meas_std**2
        gain = cov[:, :, 0] / s[:, None]  # (n, k)
        self._sx[idx] += gain * (z[:, :1] - self._sx[idx, :1])
        self._sy[idx] += gain * (z[:, 1:] - self._sy[idx, :1])
        self._cov[idx] = cov - gain[:, :, None] * cov[:, None, 0, :]

    def _refresh(self, t: Track, det: Detection | None, now: float) -> None:
        cfg = self.cfg
        if det is not None:
            g = cfg.extent_gain
            t.length = max(det.length, (1 - g) * t.length + g * det.length)
            t.width = max(det.width, (1 - g) * t.width + g * det.width)
            t.yaw = det.yaw
            t.seen = now
            t.hits += 1
            t.confirmed = t.confirmed or t.hits >= cfg.confirm_hits
        speed = t.speed
        if t.moving and speed < cfg.static_below:
            t.moving = False
        elif not t.moving and speed > cfg.moving_above and t.confirmed:
            t.moving = True
        if t.moving or not t.confirmed:
            t.still = None
        elif t.still is None:
            t.still = (t.x, t.y, now)

    def _birth(self, det: Detection, z: FloatArray, now: float, index: int) -> None:
        cfg = self.cfg
        if len(self.tracks) >= cfg.max_tracks:
            return
        k = cfg.order
        stds = [cfg.meas_std, cfg.initial_speed_std, cfg.initial_accel_std][:k]
        start = np.zeros((1, k))
        self._sx = np.vstack((self._sx, start))
        self._sy = np.vstack((self._sy, start))
        self._sx[-1, 0], self._sy[-1, 0] = z[0], z[1]
        self._cov = np.concatenate((self._cov, np.diag(np.square(stds))[None]), axis=0)
        yaw = det.yaw  # already in the tracking frame
        track = Track(self._next_id, now, now, det.length, det.width, yaw, float(z[0]), float(z[1]))
        track.position_std = cfg.meas_std
        track.detection = index
        self.tracks.append(track)
        self._next_id += 1

    def update(self, detections: list[Detection], pose: Pose2, now: float) -> list[Track]:
        """One scan: ``detections`` in the car frame at ``pose`` (tracking frame), taken at
        ``now``. Returns the confirmed tracks."""
        if self.time is not None:
            self._predict(now - self.time)
        self.time = now
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        world = [
            replace(
                d, x=pose.x + c * d.x - s * d.y, y=pose.y + s * d.x + c * d.y, yaw=d.yaw + pose.yaw
            )
            for d in detections
        ]
        z = np.array([(d.x, d.y) for d in world], dtype=np.float64).reshape(-1, 2)
        matched: dict[int, int] = {}
        if self.tracks and len(z):
            costs = self._costs(z)
            rows, cols = linear_sum_assignment(costs)
            matched = {
                int(i): int(j)
                for i, j in zip(rows.tolist(), cols.tolist(), strict=True)
                if costs[i, j] < UNASSIGNED
            }
            if matched:
                self._correct(list(matched), z[list(matched.values())])
        self._export()
        for i, t in enumerate(self.tracks):
            j = matched.get(i)
            t.detection = -1 if j is None else j
            self._refresh(t, world[j] if j is not None else None, now)
        taken = set(matched.values())
        for j, det in enumerate(world):
            if j not in taken:
                self._birth(det, z[j], now, j)
        self._drop(now)
        return self.confirmed

    def _export(self) -> None:
        """The filters' states into the tracks' fields."""
        k = self.cfg.order
        sx, sy = self._sx.tolist(), self._sy.tolist()
        var = self._cov[:, 0, 0].tolist()
        for t, ex, ey, v in zip(self.tracks, sx, sy, var, strict=True):
            t.x, t.vx, t.y, t.vy = ex[0], ex[1], ey[0], ey[1]
            t.ax, t.ay = (ex[2], ey[2]) if k == 3 else (0.0, 0.0)
            t.position_std = math.sqrt(max(v, 0.0))

    def _drop(self, now: float) -> None:
        keep = [i for i, t in enumerate(self.tracks) if now - t.seen <= self.cfg.drop_after]
        if len(keep) == len(self.tracks):
            return
        self.tracks = [self.tracks[i] for i in keep]
        self._sx, self._sy, self._cov = self._sx[keep], self._sy[keep], self._cov[keep]
