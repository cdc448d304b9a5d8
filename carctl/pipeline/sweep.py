"""The corridor the car sweeps along a steering arc, and how far along it the scan is free.

The emergency stop (:mod:`carctl.safety.estop`) brakes when every arc the car could take is
blocked inside its stopping distance; a driver that races close to the walls (the race
driver) asks the same question of the same scan, so it can slow down before the stop
would have to. One implementation serves both, so they never disagree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from carctl.config import CarConfig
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
    if min_beams <= 1 or ranges.shape[0] == 0:
        return valid
    r = np.where(valid, ranges, np.nan)
    step = np.abs(r[1:] - r[:-1])
    tol = AGREE_ABS + AGREE_REL * np.fmin(r[:-1], r[1:])
    # Runs of joined beams: a run starts where the previous pair is not joined. NaN (a
    # beam without a return) never joins.
    starts = np.empty(r.shape[0], dtype=np.bool_)
    starts[0] = True
    breaks = starts[1:]
    np.less_equal(step, tol, out=breaks)  # the pairs joined ...
    np.logical_not(breaks, out=breaks)  # ... and where a run starts
    run = np.cumsum(starts)  # runs numbered from 1: bincount's slot 0 stays empty
    length = np.bincount(run)
    keep: npt.NDArray[np.bool_] = valid & (length[run] >= min_beams)
    return keep


def without_lone_returns(scan: Scan) -> Scan:
    """The scan with every return no neighbouring beam agrees with taken out (no return).
    A spurious short beam among a wall's returns bends the wall's circle toward the car,
    and WF5 then steers for a wall that is not there."""
    r = np.asarray(scan.ranges, dtype=np.float64)
    valid = np.isfinite(r) & (r >= scan.range_min)
    kept = supported_returns(r, valid, 2)
    return replace(scan, ranges=np.where(kept | ~valid, r, np.inf))


def stopping_distance(speed: float, mu: float, margin: float) -> float:
    """v²/(2 μ g) + margin: how far ahead an object must be for the car to stop in time."""
    return speed * speed / (2.0 * max(mu, 1e-3) * G) + margin


@dataclass(frozen=True)
class Sweep:
    """The car's footprint and where its LiDAR sits, with the corridor's side margin."""

    car: CarConfig
    mount_x: float
    side_margin: float
    min_beams: int = 1  # adjacent agreeing beams a return needs to count (supported_returns)

    def returns(self, scan: Scan, reach: float = math.inf) -> tuple[FloatArray, FloatArray]:
        """The valid returns in the car frame (x forward from the centre of mass, y left)
        that can stand in a corridor: none behind the centre of mass (their angle along
        every arc is negative) and, for a finite ``reach``, none so far that it could not
        be nearer than the reach."""
        valid = np.isfinite(scan.ranges) & (scan.ranges >= scan.range_min)
        valid = supported_returns(scan.ranges, valid, self.min_beams)
        if math.isfinite(reach):
            valid &= scan.ranges <= reach + self.car.length + self.car.width + self.mount_x
        r = scan.ranges[valid]
        cos, sin = beam_trig(scan)
        x = r * cos[valid] + self.mount_x
        y = r * sin[valid]
        ahead = x >= 0.0
        return x[ahead], y[ahead]

    def nearest_on_arcs(self, x: FloatArray, y: FloatArray, steerings: list[float]) -> list[float]:
        """Per steering angle, the path distance from the front bumper to the closest point
        inside its corridor (inf when clear), for points in the car frame. The lateral
        offsets of all arcs come in one pass and the angle along an arc only for the points
        within the corridor's width (the only ones that can count); the result is, to the
        bit, that of testing every point against one arc at a time."""
        half = self.car.width / 2.0 + self.side_margin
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
            # All arcs turn one way: a point more than the half width on the other side is
            # outside every corridor (its distance from the centre exceeds r + half).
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
        # radius - side, as (side - radius) negated: the same bits.
        along = np.arctan2(x[ret], -across[arc, ret]) * radius[arc] - bumper
        keep = along > 0.0
        nearest = np.full(len(curved), np.inf)
        np.minimum.at(nearest, arc[keep], along[keep])
        for j, i in enumerate(curved):
            out[i] = float(nearest[j])
        return out

    def free_path(
        self, scan: Scan, speed: float, mu: float, steering: float, reach: float = math.inf
    ) -> float:
        """The longest free path over the arcs from straight on, through the requested one,
        to the tightest the tyres allow on that side: the driver's steering is a momentary
        correction, not a promise to hold one arc for metres. Returns farther than
        ``reach`` are left out (a path that long is free enough for the caller)."""
        x, y = self.returns(scan, reach)
        return self.free_path_points(x, y, speed, mu, steering)

    def free_path_points(
        self, x: FloatArray, y: FloatArray, speed: float, mu: float, steering: float
    ) -> float:
        """:meth:`free_path` for points (x forward, y left of the centre of mass)."""
        return max(self.nearest_on_arcs(x, y, self.arcs(speed, mu, steering)))

    def arcs(self, speed: float, mu: float, steering: float) -> list[float]:
        """The steering angles whose arcs are tried."""
        if abs(steering) < STRAIGHT:
            # No side to turn to yet, but even a small angle bends the path: 0.01 rad moves
            # it 0.15 m sideways over 3 m, about half the car's width.
            return [steering, 0.0]
        car = self.car
        limit = min(car.max_steering_angle, steering_limit(speed, mu, car.wheelbase))
        tightest = math.copysign(max(limit, abs(steering)), steering)
        return [steering, *spaced_from_zero(tightest, TIGHTER_ARCS)]


def spaced_from_zero(stop: float, n: int) -> list[float]:
    """``np.linspace(0.0, stop, n)`` as floats, the same to the bit (i × (stop / (n - 1))
    + 0.0, the last one ``stop`` itself) without its per-call cost, for ``n`` >= 2 and a
    ``stop`` whose step is not zero."""
    step = stop / (n - 1)
    return [*(i * step + 0.0 for i in range(n - 1)), stop]
