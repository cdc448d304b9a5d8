"""Where the emergency stop would see the raceline's way blocked, planned from the map.

The stop (:mod:`carctl.safety.estop`) brakes when every arc from straight on to the
tightest the tyres allow is blocked inside the stopping distance v²/(2 μ g) + margin of
the requested speed. A raceline brakes at the tyres' limit toward the outer wall of a
bend, later than a straight stop could clear it, and at the limit the car's nose points
into the turn by the body slip, toward the inner wall at the apex. So on a clean lap the
stop would fire at many bends. Placed on the line with the heading and steering of a
steady turn at the tested speed, the car's swept arcs are measured against the map's
walls, and where the planned request would be too fast for them the fastest request that
keeps one arc clear becomes a cap of the profile: the line slows a little earlier,
smoothly, instead of being stopped.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from carctl.messages import FloatArray
from carctl.pipeline.physics import G
from carctl.pipeline.race.handling import Handling
from carctl.pipeline.race.raceline import Corridor, Extra, Raceline
from carctl.pipeline.speed_profile import planned_acceleration
from carctl.pipeline.sweep import STRAIGHT, Sweep, stopping_distance

SAMPLE = 0.25
"""m between the line's points that are checked (the cap holds to the next one)."""

SLIP_ALLOWANCE = 0.3
"""The body slip is taken this much larger than in a steady turn: turning in, the yaw
overshoots it."""

APEX_MARGIN = 0.07
"""m the stop's corridor keeps from the inner wall at the apex: the LiDAR's noise (3σ) and
the car a few centimetres inside its line."""

TURN_IN = 1.1 * STRAIGHT
"""rad: the least steering into a bend of the line (see :func:`turn_in`)."""

TURN_IN_KAPPA = 0.02
"""1/m: a line curving this much is a bend to steer into."""

HORIZON = 12.0
"""m: walls farther than this never stand inside a stopping distance (10 m/s at μ 0.5)."""


def request_caps(
    line: Raceline,
    requests: FloatArray,
    walls: FloatArray,
    handling: Handling,
    sweep: Sweep,
    margin: float,
) -> FloatArray:
    """The fastest request at each point of ``line`` (``inf``: no cap) for which the
    stop finds an arc clear of ``walls`` beyond the stopping distance plus ``margin``,
    where the planned ``requests`` would not."""
    n = len(line.path)
    caps = np.full(n, math.inf)
    if len(walls) == 0:
        return caps
    tree = cKDTree(walls)
    step = max(1, round(SAMPLE / line.ds))
    tangent = np.roll(line.path, -1, axis=0) - np.roll(line.path, 1, axis=0)
    headings = np.arctan2(tangent[:, 1], tangent[:, 0])
    accel = planned_acceleration(line.v, line.ds)
    for i in range(0, n, step):
        u = float(requests[i])
        if u < 0.3:
            continue
        near = walls[tree.query_ball_point(line.path[i], HORIZON)]
        if len(near) == 0:
            continue
        a_long = handling.tyre_accel(float(accel[i]), float(line.v[i]))
        check = _Check(near - line.path[i], float(line.kappa[i]), float(headings[i]), a_long)
        if not check.clear(u, handling, sweep, margin):
            caps[i : i + step] = check.fastest(u, handling, sweep, margin)
    return caps


class _Check:
    """One point of the line: the walls around it, its curvature and heading."""

    def __init__(self, rel: FloatArray, kappa: float, heading: float, a_long: float) -> None:
        self.rel = rel
        self.kappa = kappa
        self.heading = heading
        self.a_long = a_long

    def clear(self, speed: float, handling: Handling, sweep: Sweep, margin: float) -> bool:
        # At the limit the nose points into the turn by the body slip of that speed.
        steady = handling.steady(speed, self.kappa, self.a_long)
        slip = steady.body_slip * (1.0 + SLIP_ALLOWANCE)
        yaw = self.heading - slip
        c, s = math.cos(yaw), math.sin(yaw)
        x = c * self.rel[:, 0] + s * self.rel[:, 1]
        y = -s * self.rel[:, 0] + c * self.rel[:, 1]
        ahead = x > 0.0
        x, y = x[ahead], y[ahead]
        free = max(
            sweep.free_path_points(x, y, speed, handling.mu, a)
            for a in {steady.steering, turn_in(steady.steering, self.kappa)}
        )
        return free >= stopping_distance(speed, handling.mu, margin)

    def fastest(self, below: float, handling: Handling, sweep: Sweep, margin: float) -> float:
        """The largest speed under ``below`` that is clear, by bisection."""
        lo, hi = 0.0, below
        for _ in range(12):
            mid = 0.5 * (lo + hi)
            if self.clear(mid, handling, sweep, margin):
                lo = mid
            else:
                hi = mid
        return lo


def apex_clearance(
    corridor: Corridor,
    line: Raceline,
    handling: Handling,
    sweep: Sweep,
    keep_out: float,
) -> Extra:
    """The clearance the line needs beyond ``keep_out`` on the inner side of its bends.

    At the limit the nose points into the turn by the body slip β, so the stop's corridor
    (half the car's width plus its side margin each side of the car's axis) starts at the
    front bumper already β × (half the car's length) farther in than the line, and goes on
    leaving it inward, by up to β x − κ x²/2 at x ahead, until the bend's inner wall falls
    away. The wall must stay outside it, with room for the LiDAR's noise and the car
    running a little inside its line.
    """
    n = len(corridor.center)
    left, right = np.zeros(n), np.zeros(n)
    _, idx = cKDTree(line.path).query(corridor.center)
    accel = planned_acceleration(line.v, line.ds)
    half = sweep.car.width / 2.0 + sweep.side_margin
    bumper = sweep.car.length / 2.0
    for i, k in enumerate(np.asarray(idx, dtype=np.int64)):
        kappa, v = abs(float(line.kappa[k])), float(line.v[k])
        if kappa < 1e-3:
            continue
        a_long = handling.tyre_accel(float(accel[k]), v)
        beta = abs(handling.steady(v, float(line.kappa[k]), a_long).body_slip)
        beta *= 1.0 + SLIP_ALLOWANCE
        x = max(bumper, beta / kappa)
        need = half + APEX_MARGIN + beta * x - 0.5 * kappa * x * x - keep_out
        if need > 0.0:
            if line.kappa[k] > 0.0:
                left[i] = need
            else:
                right[i] = need
    return Extra(left, right)


def turn_in(steering: float, kappa: float) -> float:
    """The steering, at least ``TURN_IN`` into a bend of curvature ``kappa``.

    Braking into a bend the car steers less than the bend's geometry (braking unloads the
    rear), and for a moment the request may point almost straight on: the stop then
    judges only the straight arc, which meets the bend's outer wall. A wheel angle just
    past the stop's straight-on threshold into the bend (a hair more than the car needs,
    for one scan) lets it judge the arcs into the bend, which the car is driving.
    """
    if abs(steering) >= STRAIGHT or abs(kappa) < TURN_IN_KAPPA:
        return steering
    return math.copysign(TURN_IN, kappa)


def speed_for_path(free: float, mu: float, margin: float) -> float:
    """The request whose stopping distance plus ``margin`` is ``free``."""
    return math.sqrt(max(0.0, 2.0 * mu * G * (free - margin)))
