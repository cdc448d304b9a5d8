"""The car's motion from one scan to the next: odometry refined by matching the scans.

A tracker needs the car's own motion to tell a moving object from a static one, and the
yaw rate matters most: an error ω makes an object r metres away seem to move at r·ω. The
wheel speed and the commanded steering alone are 0.2 rad/s off at WF5's pace (the tyres
slip, the servo lags; measured in ``docs/racing.md``), 0.6 m/s of false motion at 3 m. So
the odometry's motion is only the prior of a scan-to-scan match.

The match is projective point-to-line ICP: each point of the new scan, moved by the
motion guess into the previous scan's frame, is paired with the previous scan's return on
the beam it falls on (no search: the beam index is its angle), and the residual is the
distance along that return's normal. A few Gauss-Newton steps, with Huber weights and a
weak tie to the prior for the directions the walls leave open (along a straight), take a
fraction of a millisecond. A match with too few pairs keeps the prior.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from carctl.messages import FloatArray, Scan
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.points import beam_trig
from carctl.pipeline.racing.odometry import Odometry, ServoModel
from carctl.pipeline.tracking import Pose2


@dataclass(frozen=True)
class MatchConfig:
    stride: int = 4  # every 4th beam of the new scan is matched
    max_range: float = 15.0  # m
    gates: tuple[float, ...] = (0.3, 0.1)  # m: the pairing gate of each Gauss-Newton step
    huber: float = 0.03  # m
    edge_gap: float = 0.2  # m between neighbours beyond which a return has no normal
    prior_weight: float = 0.02  # share of the summed weights tying x, y to the prior
    min_pairs: int = 40


@dataclass(frozen=True)
class Motion:
    """A rigid motion (x, y, θ) of the sensor frame between two scans."""

    x: float
    y: float
    yaw: float

    def apply(self, p: Pose2) -> Pose2:
        c, s = math.cos(p.yaw), math.sin(p.yaw)
        return Pose2(p.x + c * self.x - s * self.y, p.y + s * self.x + c * self.y, p.yaw + self.yaw)


def _conjugate(m: Motion, mount_x: float) -> Motion:
    """The sensor frame's motion ``m`` as the motion of the car's centre of mass, the
    sensor being ``mount_x`` ahead of it: M · m · M⁻¹."""
    c, s = math.cos(m.yaw), math.sin(m.yaw)
    return Motion(m.x + mount_x - mount_x * c, m.y - mount_x * s, m.yaw)


def _sensor_motion(m: Motion, mount_x: float) -> Motion:
    """The centre of mass's motion ``m`` as the sensor's: M⁻¹ · m · M."""
    c, s = math.cos(m.yaw), math.sin(m.yaw)
    return Motion(m.x + mount_x * c - mount_x, m.y + mount_x * s, m.yaw)


class Reference:
    """One scan's returns with normals, laid out over a whole revolution of beam angles
    so that any direction's beam is one index away: rows nx, ny, the offset n·p of the
    return's wall line, and 1 where the return has a normal (zeros where it has none: no
    echo, an edge, or a direction outside the sensor's fan)."""

    def __init__(self, scan: Scan, cfg: MatchConfig) -> None:
        cos, sin = beam_trig(scan)
        n = scan.ranges.shape[0]
        with np.errstate(invalid="ignore"):
            valid = (scan.ranges >= scan.range_min) & (scan.ranges <= cfg.max_range + 1.0)
        r = np.where(valid, scan.ranges, 0.0)
        x, y = r * cos, r * sin
        # Tangent from the two neighbours; only where all three returns are there.
        tx, ty = x[2:] - x[:-2], y[2:] - y[:-2]
        length = np.hypot(tx, ty)
        ok = valid[2:] & valid[:-2] & valid[1:-1] & (length <= 2.0 * cfg.edge_gap)
        ok &= length > 1e-9
        inv = ok / np.where(ok, length, 1.0)
        self.inc = scan.angle_increment
        per_rev = round(2.0 * math.pi / self.inc)
        # Index of the beam a direction falls on: angle / inc + offset, rounded down; the
        # offset puts -π at 0, so every direction has an index in [0, per_rev].
        self.offset = per_rev / 2.0 + 0.5
        first = round(scan.angle_min / self.inc + per_rev / 2.0) + 1
        self.rows = np.zeros((4, per_rev + 2))
        rows = self.rows[:, first : first + n - 2]
        np.multiply(ty, -inv, out=rows[0])
        np.multiply(tx, inv, out=rows[1])
        rows[2] = rows[0] * x[1:-1]
        rows[2] += rows[1] * y[1:-1]
        rows[3] = ok


def _solve3(h: FloatArray, g: FloatArray) -> tuple[float, float, float] | None:
    """h⁻¹ g for a symmetric 3 × 3 h (Cramer's rule: numpy's solver costs more than the
    arithmetic for one small system)."""
    a, b, c = float(h[0, 0]), float(h[0, 1]), float(h[0, 2])
    e, f, i = float(h[1, 1]), float(h[1, 2]), float(h[2, 2])
    co_a = e * i - f * f
    co_b = c * f - b * i
    co_c = b * f - c * e
    det = a * co_a + b * co_b + c * co_c
    if abs(det) < 1e-18:
        return None
    g0, g1, g2 = float(g[0]), float(g[1]), float(g[2])
    x = (co_a * g0 + co_b * g1 + co_c * g2) / det
    y = (co_b * g0 + (a * i - c * c) * g1 + (b * c - a * f) * g2) / det
    z = (co_c * g0 + (b * c - a * f) * g1 + (a * e - b * b) * g2) / det
    return x, y, z


def match(ref: Reference, scan: Scan, prior: Motion, cfg: MatchConfig) -> tuple[Motion, int]:
    """The sensor's motion from ``ref``'s scan to ``scan``, from ``prior``; and how many
    pairs the last step used (below ``cfg.min_pairs`` the prior is returned).

    Written for few numpy calls per step: on a few hundred points each costs more than
    its arithmetic."""
    cos, sin = beam_trig(scan)
    r = scan.ranges[:: cfg.stride]
    with np.errstate(invalid="ignore"):
        keep = (r >= scan.range_min) & (r <= cfg.max_range)
    r = r[keep]
    m = r.shape[0]
    pts = np.empty((3, m))  # homogeneous: one product turns and shifts them
    np.multiply(r, cos[:: cfg.stride][keep], out=pts[0])
    np.multiply(r, sin[:: cfg.stride][keep], out=pts[1])
    pts[2] = 1.0
    jac = np.empty((3, m))
    x, y, th = prior.x, prior.y, prior.yaw
    used = 0
    scale = 1.0 / ref.inc
    for gate in cfg.gates:
        c, s = math.cos(th), math.sin(th)
        q = np.array([[c, -s, x], [s, c, y]]) @ pts  # the points in the old scan's frame
        k = (np.arctan2(q[1], q[0]) * scale + ref.offset).astype(np.int64)
        nx, ny, off, ok = ref.rows.take(k, axis=1)
        res = nx * q[0]
        res += ny * q[1]
        res -= off
        size = np.abs(res)
        w = np.maximum(size, cfg.huber)
        np.divide(cfg.huber, w, out=w)  # Huber: 1 inside, falling outside
        w *= ok * (size <= gate)
        used = int(np.count_nonzero(w))
        if used < cfg.min_pairs:
            return prior, used
        jac[0] = nx
        jac[1] = ny
        # ∂res/∂θ = n · (−(q_y − y), q_x − x)
        np.subtract(ny * (q[0] - x), nx * (q[1] - y), out=jac[2])
        wj = jac * w
        h = wj @ jac.T
        g = wj @ res
        lam = cfg.prior_weight * float(w.sum())
        h[0, 0] += lam
        h[1, 1] += lam
        g[0] += lam * (x - prior.x)
        g[1] += lam * (y - prior.y)
        step = _solve3(h, g)
        if step is None:
            return prior, 0
        x, y, th = x - step[0], y - step[1], th - step[2]
    return Motion(x, y, th), used


class EgoMotion:
    """The car's pose in a fixed frame (the odometry's, starting at the origin), from the
    wheel speed and steering refined by scan matching; ``matched`` says whether the last
    scan's match was used."""

    def __init__(self, wheelbase: float, mount_x: float, cfg: MatchConfig | None = None) -> None:
        self.cfg = cfg or MatchConfig()
        self.mount_x = mount_x
        self.odometry = Odometry(wheelbase, ServoModel())
        self.pose = Pose2(0.0, 0.0, 0.0)
        self.matched = False
        self.pairs = 0
        self._ref: Reference | None = None
        self._stamp: float | None = None

    def reset(self) -> None:
        self.odometry.reset()
        self.pose = Pose2(0.0, 0.0, 0.0)
        self.matched = False
        self._ref = None
        self._stamp = None

    def update(self, scan: Scan, est: VehicleEstimate) -> Pose2:
        before = self.odometry.pose
        after = self.odometry.update(scan.stamp, est)
        # The odometry's motion in the car frame at the previous scan.
        c, s = math.cos(before.yaw), math.sin(before.yaw)
        dx, dy = after.x - before.x, after.y - before.y
        prior_com = Motion(c * dx + s * dy, -s * dx + c * dy, after.yaw - before.yaw)
        ref = self._ref
        self._ref = Reference(scan, self.cfg)
        fresh = self._stamp is not None and 0.0 < scan.stamp - self._stamp <= 0.2
        self._stamp = scan.stamp
        if ref is None or not fresh:
            self.matched = False
            return self.pose
        prior = _sensor_motion(prior_com, self.mount_x)
        sensor, self.pairs = match(ref, scan, prior, self.cfg)
        self.matched = self.pairs >= self.cfg.min_pairs
        self.pose = _conjugate(sensor, self.mount_x).apply(self.pose)
        return self.pose
