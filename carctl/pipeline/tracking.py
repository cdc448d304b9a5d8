"""Tracking moving objects: a constant-velocity Kalman filter per object, in a fixed frame.

Each scan's detections (car frame) are moved into the frame the ego pose is given in
(the map's, or integrated odometry's), associated with the tracks by Mahalanobis
distance under a χ² gate (optimal assignment, scipy's ``linear_sum_assignment``), and
each track is updated; unmatched detections start tentative tracks that are confirmed
after a few hits, and tracks unseen for a while are dropped. A track's speed over the
ground tells a moving car from a static box (with hysteresis, so a box never flickers
into motion on one noisy fit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from carctl.messages import FloatArray
from carctl.pipeline.shapes import Detection

GATE_CHI2_99 = 9.21  # χ² with 2 degrees of freedom, 99 %
UNASSIGNED = 1e9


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
    accel_std: float = 4.0  # m/s² of unmodelled acceleration (white-noise CV model)
    meas_std: float = 0.05  # m of a rectangle centre's noise
    initial_speed_std: float = 4.0  # m/s: a new track's velocity is unknown
    gate: float = GATE_CHI2_99
    confirm_hits: int = 3
    drop_after: float = 0.4  # s unseen
    moving_above: float = 0.5  # m/s: a track starts moving
    static_below: float = 0.25  # m/s: … and stops
    extent_gain: float = 0.2  # share of a new fit taken into the extent
    max_tracks: int = 24


@dataclass
class Track:
    """One object: state (x, y, vx, vy) in the tracking frame with its covariance."""

    id: int
    state: FloatArray
    cov: FloatArray
    born: float
    seen: float
    length: float
    width: float
    yaw: float
    hits: int = 1
    confirmed: bool = False
    moving: bool = False

    @property
    def x(self) -> float:
        return float(self.state[0])

    @property
    def y(self) -> float:
        return float(self.state[1])

    @property
    def vx(self) -> float:
        return float(self.state[2])

    @property
    def vy(self) -> float:
        return float(self.state[3])

    @property
    def speed(self) -> float:
        return math.hypot(self.vx, self.vy)

    @property
    def heading(self) -> float | None:
        """Direction of motion, once there is motion to tell it."""
        return math.atan2(self.vy, self.vx) if self.moving else None

    def at(self, t: float) -> tuple[float, float]:
        """Where the track predicts the object at time ``t`` (constant velocity)."""
        dt = t - self.seen
        return self.x + self.vx * dt, self.y + self.vy * dt


_H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])


class Tracker:
    """Feed :meth:`update` once per scan with that scan's detections and the ego pose."""

    def __init__(self, cfg: TrackerConfig | None = None) -> None:
        self.cfg = cfg or TrackerConfig()
        self.tracks: list[Track] = []
        self.time: float | None = None
        self._next_id = 1

    def reset(self) -> None:
        self.tracks.clear()
        self.time = None

    @property
    def confirmed(self) -> list[Track]:
        return [t for t in self.tracks if t.confirmed]

    def _predict(self, dt: float) -> None:
        if dt <= 0.0:
            return
        f = np.eye(4)
        f[0, 2] = f[1, 3] = dt
        q = self.cfg.accel_std**2
        g = np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]]) * q
        qm = np.zeros((4, 4))
        qm[np.ix_([0, 2], [0, 2])] = g
        qm[np.ix_([1, 3], [1, 3])] = g
        for t in self.tracks:
            t.state = f @ t.state
            t.cov = f @ t.cov @ f.T + qm

    def _costs(self, z: FloatArray) -> FloatArray:
        r = np.eye(2) * self.cfg.meas_std**2
        costs = np.full((len(self.tracks), len(z)), UNASSIGNED)
        for i, t in enumerate(self.tracks):
            s_inv = np.linalg.inv(_H @ t.cov @ _H.T + r)
            d = z - t.state[:2]
            m = np.einsum("ni,ij,nj->n", d, s_inv, d)
            costs[i] = np.where(m <= self.cfg.gate, m, UNASSIGNED)
        return costs

    def _correct(self, t: Track, det: Detection, z: FloatArray, now: float) -> None:
        r = np.eye(2) * self.cfg.meas_std**2
        s = _H @ t.cov @ _H.T + r
        k = t.cov @ _H.T @ np.linalg.inv(s)
        t.state = t.state + k @ (z - t.state[:2])
        t.cov = (np.eye(4) - k @ _H) @ t.cov
        g = self.cfg.extent_gain
        t.length = max(det.length, (1 - g) * t.length + g * det.length)
        t.width = max(det.width, (1 - g) * t.width + g * det.width)
        t.yaw = det.yaw
        t.seen = now
        t.hits += 1
        t.confirmed = t.confirmed or t.hits >= self.cfg.confirm_hits
        speed = t.speed
        if t.moving and speed < self.cfg.static_below:
            t.moving = False
        elif not t.moving and speed > self.cfg.moving_above and t.confirmed:
            t.moving = True

    def _birth(self, det: Detection, z: FloatArray, now: float) -> None:
        if len(self.tracks) >= self.cfg.max_tracks:
            return
        cov = np.diag([self.cfg.meas_std**2] * 2 + [self.cfg.initial_speed_std**2] * 2).astype(
            np.float64
        )
        state = np.array([z[0], z[1], 0.0, 0.0])
        yaw = det.yaw  # already in the tracking frame
        self.tracks.append(Track(self._next_id, state, cov, now, now, det.length, det.width, yaw))
        self._next_id += 1

    def update(self, detections: list[Detection], pose: Pose2, now: float) -> list[Track]:
        """One scan: ``detections`` in the car frame at ``pose`` (tracking frame), taken at
        ``now``. Returns the confirmed tracks."""
        if self.time is not None:
            self._predict(now - self.time)
        self.time = now
        z = np.array([pose.to_world(d.x, d.y) for d in detections], dtype=np.float64)
        z = z.reshape(-1, 2)
        assigned: set[int] = set()
        if self.tracks and len(z):
            costs = self._costs(z)
            rows, cols = linear_sum_assignment(costs)
            for i, j in zip(rows.tolist(), cols.tolist(), strict=True):
                if costs[i, j] < UNASSIGNED:
                    det = detections[j]
                    world_det = Detection(
                        float(z[j, 0]), float(z[j, 1]), det.yaw + pose.yaw, det.length,
                        det.width, det.points,
                    )  # fmt: skip
                    self._correct(self.tracks[i], world_det, z[j], now)
                    assigned.add(j)
        for j, det in enumerate(detections):
            if j not in assigned:
                world = Detection(
                    float(z[j, 0]), float(z[j, 1]), det.yaw + pose.yaw, det.length,
                    det.width, det.points,
                )  # fmt: skip
                self._birth(world, z[j], now)
        drop = self.cfg.drop_after
        self.tracks = [t for t in self.tracks if now - t.seen <= drop]
        return self.confirmed
