"""Curve detection, curve entry and upper wall.

Described in docs/algorithms.md#4-curve-ahead-entry-and-upper-wall.

Approaching a curve, one circle per wall fits neither the straight the car is on nor the
curve ahead. When the outer wall already bends (its centre lies on the inner side) and is
clearly tighter than the inner wall, a curve lies ahead: the inner wall's farthest point is
the curve entry, the outer wall's points beyond it form the upper wall with its own circle,
and the walls before the entry are refitted without them. No curve ahead means the car is
in one (a straight is a curve with a huge radius).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from carctl.messages import FloatArray
from carctl.pipeline.circle import INVALID_CIRCLE, Circle, fit_circle
from carctl.pipeline.walls import Walls

UPPER_WALL_REACH = 1.5
"""How far (m) before the entry the outer wall's points already belong to the upper wall."""

STRAIGHT_RADIUS = 300.0
"""Outer circles wider than this are straights: their centre side is noise, not a curve.

A noisy 10 m straight fits radii above 1 km; a 90° corner 20 m ahead still fits ~200 m."""


class CurveDirection(Enum):
    NONE = "none"
    LEFT = "left"
    RIGHT = "right"


@dataclass(frozen=True)
class CurveInfo:
    """The wall model after curve detection: refitted walls, and the curve ahead if any."""

    direction: CurveDirection
    left: Circle
    right: Circle
    upper: Circle
    entry: tuple[float, float] | None
    upper_x: FloatArray
    upper_y: FloatArray

    @property
    def ahead(self) -> bool:
        return self.direction is not CurveDirection.NONE


def detect_curve(left: Circle, right: Circle, proportion: float) -> CurveDirection:
    """Which curve, if any, lies ahead, from the two wall circles alone."""
    if not (left.valid and right.valid):
        return CurveDirection.NONE
    if right.r < STRAIGHT_RADIUS and right.cy > 0.0 and left.r > proportion * right.r:
        return CurveDirection.LEFT
    if left.r < STRAIGHT_RADIUS and left.cy < 0.0 and right.r > proportion * left.r:
        return CurveDirection.RIGHT
    return CurveDirection.NONE


def analyse_curve(walls: Walls, left: Circle, right: Circle, proportion: float) -> CurveInfo:
    """Find the curve ahead, its entry and upper wall, and refit the walls before it."""
    empty = walls.left_x[:0]
    direction = detect_curve(left, right, proportion)
    if direction is CurveDirection.NONE:
        return CurveInfo(direction, left, right, INVALID_CIRCLE, None, empty, empty)
    if direction is CurveDirection.LEFT:
        inner_x, inner_y, outer_x, outer_y = (
            walls.left_x,
            walls.left_y,
            walls.right_x,
            walls.right_y,
        )
    else:
        inner_x, inner_y, outer_x, outer_y = (
            walls.right_x,
            walls.right_y,
            walls.left_x,
            walls.left_y,
        )
    k = int(np.argmax(inner_x))
    entry = (float(inner_x[k]), float(inner_y[k]))
    beyond = outer_x > entry[0] - UPPER_WALL_REACH
    ux, uy = outer_x[beyond], outer_y[beyond]
    upper = fit_circle(ux, uy)
    before = ~beyond
    outer = fit_circle(outer_x[before], outer_y[before])
    if not outer.valid:
        outer = right if direction is CurveDirection.LEFT else left
    if direction is CurveDirection.LEFT:
        return CurveInfo(direction, left, outer, upper, entry, ux, uy)
    return CurveInfo(direction, outer, right, upper, entry, ux, uy)


PREVIEW_STEP = 0.5
"""Spacing (m) of the traced centre points."""

PREVIEW_STRIDE = 2
"""The trace measures distances to every 2nd wall point."""

PREVIEW_STEPS = 24
"""Traced centre points: 12 m ahead, past the braking distance from the top speed."""


@dataclass(frozen=True)
class CentrePreview:
    """The track centre traced ahead from the wall points: distance along it and curvature.

    ``half_width`` is half the gap between the left and right wall points nearest the car,
    where the trace starts (0 when a wall has none): two returns the track lies between,
    whatever the wall circles say.
    """

    x: FloatArray
    y: FloatArray
    s: FloatArray
    curvature: FloatArray
    half_width: float = 0.0
    # Free room from each traced point to the wall points it was centred between (half
    # the start's width where a wall was hidden): what a pass beside another car has.
    left: FloatArray | None = None
    right: FloatArray | None = None


def _nearest(px: FloatArray, py: FloatArray, qx: float, qy: float) -> tuple[float, float, float]:
    d2 = (px - qx) ** 2 + (py - qy) ** 2
    k = int(d2.argmin())
    return float(px[k]), float(py[k]), float(d2[k])


def trace_centre(
    walls: Walls, step: float = PREVIEW_STEP, steps: int = PREVIEW_STEPS
) -> CentrePreview:
    """Follow the track centre from the car: step ahead, re-centre between the nearest left
    and right wall points, turn to the new direction; stop where the walls run out.

    Unlike the wall circles this follows any sequence of bends (an S, a kink, a bend that
    tightens), so the curvature it reports is the one the car will meet, at a known distance.
    """
    empty = np.zeros(0)
    if walls.left_x.shape[0] == 0 or walls.right_x.shape[0] == 0:
        return CentrePreview(empty, empty, empty, empty)
    lx, ly, _ = _nearest(walls.left_x, walls.left_y, 0.0, 0.0)
    rx, ry, _ = _nearest(walls.right_x, walls.right_y, 0.0, 0.0)
    width = math.hypot(lx - rx, ly - ry)
    half = width / 2.0
    xs, ys = [(lx + rx) / 2.0], [(ly + ry) / 2.0]
    room_l, room_r = [half], [half]
    # Both walls in one array, so each step measures all distances in one pass. Points
    # beyond the trace's reach plus a width are never near enough to count: drop them.
    reach = math.hypot(xs[0], ys[0]) + steps * step + width
    # Every other return: 0.5° apart they still trace a wall to a few centimetres.
    lwx, lwy = walls.left_x[::PREVIEW_STRIDE], walls.left_y[::PREVIEW_STRIDE]
    rwx, rwy = walls.right_x[::PREVIEW_STRIDE], walls.right_y[::PREVIEW_STRIDE]
    keep_l = lwx**2 + lwy**2 <= reach * reach
    keep_r = rwx**2 + rwy**2 <= reach * reach
    px = np.concatenate((lwx[keep_l], rwx[keep_r]))
    py = np.concatenate((lwy[keep_l], rwy[keep_r]))
    n_left = int(np.count_nonzero(keep_l))
    if n_left == 0 or n_left == px.shape[0]:
        one = np.asarray([half])
        return CentrePreview(
            np.asarray(xs), np.asarray(ys), np.zeros(1), np.zeros(1), half, one, one.copy()
        )
    # The loop's passes write into arrays made once, with q held in 0-d arrays: numpy
    # converts a Python float operand anew on every call, which costs more than a pass
    # over a few hundred points. Same operations on the same values: the same bits.
    sub, mul, add = np.subtract, np.multiply, np.add
    d2 = np.empty_like(px)
    tmp = np.empty_like(px)
    d2_left, d2_right = d2[:n_left], d2[n_left:]
    q_x, q_y = np.empty(()), np.empty(())
    hx, hy = 1.0, 0.0
    for _ in range(steps):
        qx, qy = xs[-1] + step * hx, ys[-1] + step * hy
        q_x[()] = qx
        q_y[()] = qy
        sub(px, q_x, d2)
        mul(d2, d2, d2)
        sub(py, q_y, tmp)
        mul(tmp, tmp, tmp)
        add(d2, tmp, d2)
        kl = int(d2_left.argmin())
        kr = n_left + int(d2_right.argmin())
        lx, ly, dl = float(px[kl]), float(py[kl]), float(d2[kl])
        rx, ry, dr = float(px[kr]), float(py[kr]), float(d2[kr])
        # A wall point counts where it lies beside q, not behind it (the apex once passed).
        left_seen = dl <= width * width and abs((lx - qx) * hx + (ly - qy) * hy) <= step
        right_seen = dr <= width * width and abs((rx - qx) * hx + (ry - qy) * hy) <= step
        if left_seen and right_seen:
            cx, cy = (lx + rx) / 2.0, (ly + ry) / 2.0
        elif left_seen or right_seen:
            # The other wall is hidden (behind the apex of a bend): keep half a width off
            # the wall that is seen.
            wx, wy, dw2 = (lx, ly, dl) if left_seen else (rx, ry, dr)
            d = math.sqrt(dw2)
            if d < 1e-6:
                break
            cx, cy = wx + (qx - wx) / d * half, wy + (qy - wy) / d * half
        else:
            break  # no wall near: the centre is unknown
        dx, dy = cx - xs[-1], cy - ys[-1]
        n = math.hypot(dx, dy)
        if n < 0.5 * step or dx * hx + dy * hy <= 0.0:
            break  # no progress: the trace ran into the end of what the scan shows
        xs.append(cx)
        ys.append(cy)
        room_l.append(math.hypot(lx - cx, ly - cy) if left_seen else half)
        room_r.append(math.hypot(rx - cx, ry - cy) if right_seen else half)
        hx, hy = dx / n, dy / n
    x, y = np.asarray(xs), np.asarray(ys)
    seg_x, seg_y = x[1:] - x[:-1], y[1:] - y[:-1]
    s = np.zeros(x.shape[0])
    np.cumsum(np.hypot(seg_x, seg_y), out=s[1:])
    heading = np.arctan2(seg_y, seg_x)
    curvature = np.zeros_like(x)
    if heading.shape[0] >= 3:
        # Heading change over two segments per path length: smooths the points' noise.
        turn = (heading[2:] - heading[:-2] + math.pi) % (2.0 * math.pi) - math.pi
        length = s[3:] - s[:-3]
        curvature[2:-1] = np.abs(turn) / np.maximum(length * 2.0 / 3.0, 1e-6)
    return CentrePreview(x, y, s, curvature, half, np.asarray(room_l), np.asarray(room_r))
