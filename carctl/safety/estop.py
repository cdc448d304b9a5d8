"""Emergency stop: an object in the car's corridor inside its stopping distance brakes.

The seed braked for anything within a fixed 0.7 m window ahead, which is too late at 7 m/s
and too eager at walking pace. Here the window is the corridor the car sweeps along its
current steering arc (its width plus a margin each side) out to the distance it needs to
stop, v²/(2 μ g) plus a margin, measured from the front bumper along the arc. A straight
corridor would brake for the outer wall in every curve, and at turn-in the requested arc
still points at it, so the stop fires only if every arc from straight on to the tightest
the tyres allow on the requested side is blocked. The stop holds
until the corridor has been clear for a hold time, so a flickering return cannot make the
car lurch.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from carctl.config import CarConfig, SafetyConfig
from carctl.messages import FloatArray, Scan
from carctl.pipeline.physics import G, steering_limit
from carctl.pipeline.points import beam_trig

STRAIGHT = 0.02  # rad: a request this small is driving straight on
TIGHTER_ARCS = 6  # arcs tried from straight on to the tyres' limit
AGREE_ABS = 0.1  # m: neighbouring beams on one surface differ by less than this ...
AGREE_REL = 0.1  # ... plus this share of the range (a wall at a grazing angle, 5 m ahead)


def supported_returns(
    ranges: FloatArray, valid: npt.NDArray[np.bool_], min_beams: int
) -> npt.NDArray[np.bool_]:
    """The valid returns that belong to a run of at least ``min_beams`` adjacent beams whose
    ranges agree: a surface. A lone return (dust, a cable, a reflection; a LiDAR with 2 %
    spurious beams has one in the corridor in most scans) must not stop the car at speed,
    while anything the car can hit spans several beams (0.25° apart: 1.3 cm at 3 m)."""
    if min_beams <= 1:
        return valid
    r = np.where(valid, ranges, np.nan)
    step = np.abs(np.diff(r))
    tol = AGREE_ABS + AGREE_REL * np.fmin(r[:-1], r[1:])
    joined = step <= tol  # NaN (a beam without a return) never joins
    # Runs of joined beams: a run starts where the previous pair is not joined.
    starts = np.concatenate(([True], ~joined))
    run = np.cumsum(starts) - 1
    length = np.bincount(run)
    keep: npt.NDArray[np.bool_] = valid & (length[run] >= min_beams)
    return keep


def stopping_distance(speed: float, mu: float, margin: float) -> float:
    """v²/(2 μ g) + margin: how far ahead an object must be for the car to stop in time."""
    return speed * speed / (2.0 * max(mu, 1e-3) * G) + margin


class EmergencyStop:
    def __init__(self, config: SafetyConfig, car: CarConfig, mount_x: float) -> None:
        self.config = config
        self.car = car
        self.mount_x = mount_x
        self.active = False
        self.nearest = float("inf")
        self._last_hit = float("-inf")
        self._scan: Scan | None = None
        self._points_of: Scan | None = None
        self._points: tuple[FloatArray, FloatArray] = (np.zeros(0), np.zeros(0))

    def update(
        self, scan: Scan | None, speed: float, mu: float, now: float, steering: float = 0.0
    ) -> bool:
        """``True`` while the car must brake for an object ahead."""
        if not self.config.emergency_stop:
            self.active = False
            return False
        if scan is not None and abs(speed) >= self.config.estop_min_speed and speed > 0:
            reach = stopping_distance(speed, mu, self.config.estop_margin)
            if scan is not self._scan:  # once per scan (40 Hz), not per tick (100 Hz)
                self._scan = scan
                self.nearest = self._free_path(scan, speed, mu, steering)
            if self.nearest < reach:
                self._last_hit = now
        self.active = now - self._last_hit < self.config.estop_hold
        return self.active

    def _nearest_in_corridor(self, scan: Scan, steering: float) -> float:
        """Path distance from the front bumper to the closest return inside the corridor."""
        return self._nearest_on_arcs(scan, [steering])[0]

    def _returns(self, scan: Scan) -> tuple[FloatArray, FloatArray]:
        """The valid returns in the car frame (x from the centre of mass), once per scan."""
        if self._points_of is not scan:
            valid = np.isfinite(scan.ranges) & (scan.ranges >= scan.range_min)
            valid = supported_returns(scan.ranges, valid, self.config.estop_min_beams)
            r = scan.ranges[valid]
            cos, sin = beam_trig(scan)
            self._points = (r * cos[valid] + self.mount_x, r * sin[valid])
            self._points_of = scan
        return self._points

    def _nearest_on_arcs(self, scan: Scan, steerings: list[float]) -> list[float]:
        """:meth:`_nearest_in_corridor` for several arcs at once, the same to the bit: the
        lateral offsets of all arcs in one pass, the angle along the arc only for the
        returns within the corridor's width (the only ones that can count)."""
        x, y = self._returns(scan)
        half = self.car.width / 2.0 + self.config.estop_side_margin
        bumper = self.car.length / 2.0
        out = [math.inf] * len(steerings)
        curved: list[int] = []
        for i, steering in enumerate(steerings):
            if abs(math.tan(steering) / self.car.wheelbase) >= 1e-3:
                curved.append(i)
                continue
            along = x[np.abs(y) <= half] - bumper
            ahead = along[along > 0.0]
            out[i] = float(ahead.min()) if ahead.shape[0] else math.inf
        if not curved or x.shape[0] == 0:
            return out
        curvature = np.array([math.tan(steerings[i]) / self.car.wheelbase for i in curved])
        radius = 1.0 / np.abs(curvature)
        sign = np.where(curvature > 0, 1.0, -1.0)
        if bool((sign == sign[0]).all()):
            # All arcs turn one way: a return more than the half width on the other side
            # is outside every corridor (its distance from the centre exceeds r + half).
            keep = sign[0] * y >= -half - 1e-9
            x, y = x[keep], y[keep]
        # Right turns mirrored onto left ones, as a row per arc.
        across = sign[:, None] * y - radius[:, None]
        # Within the corridor, |hypot(x, across) - r| <= half. np.hypot is slow, so the
        # squared distance first keeps a ring a little wider than the corridor (never
        # narrower, whatever the rounding), and the test proper runs on that ring alone.
        d2 = x * x + across * across
        slack = 1e-9 * (radius + half)
        inner = np.maximum(radius - half - slack, 0.0) ** 2
        outer = (radius + half + slack) ** 2
        arc, ret = ((d2 >= inner[:, None]) & (d2 <= outer[:, None])).nonzero()
        lateral = np.abs(np.hypot(x[ret], across[arc, ret]) - radius[arc])
        band = lateral <= half
        arc, ret = arc[band], ret[band]
        side_minus_r = across[arc, ret]
        # radius - side, as (side - radius) negated: the same bits.
        along = np.arctan2(x[ret], -side_minus_r) * radius[arc] - bumper
        keep = along > 0.0
        nearest = np.full(len(curved), np.inf)
        np.minimum.at(nearest, arc[keep], along[keep])
        for j, i in enumerate(curved):
            out[i] = float(nearest[j])
        return out

    def _free_path(self, scan: Scan, speed: float, mu: float, steering: float) -> float:
        """The longest free path over the arcs from straight on, through the requested one,
        to the tightest the tyres allow on that side: the driver's steering is a momentary
        correction, not a promise to hold one arc for metres."""
        if abs(steering) < STRAIGHT:
            # No side to turn to yet, but even a small angle bends the path: 0.01 rad moves
            # it 0.15 m sideways over 3 m, about half the car's width.
            return max(self._nearest_on_arcs(scan, [steering, 0.0]))
        limit = min(self.car.max_steering_angle, steering_limit(speed, mu, self.car.wheelbase))
        tightest = math.copysign(max(limit, abs(steering)), steering)
        arcs = [steering, *np.linspace(0.0, tightest, TIGHTER_ARCS).tolist()]
        return max(self._nearest_on_arcs(scan, [float(a) for a in arcs]))

    @property
    def state(self) -> str:
        if not self.config.emergency_stop:
            return "off"
        return f"STOP (object {self.nearest:.2f} m)" if self.active else "clear"
