"""Curve detection, curve entry and upper wall (WF5 steps 3-4, seed section 7.3.1).

Approaching a curve, one circle per wall fits neither the straight the car is on nor the
curve ahead. When the outer wall already bends (its centre lies on the inner side) and is
clearly tighter than the inner wall, a curve lies ahead: the inner wall's farthest point is
the curve entry, the outer wall's points beyond it form the upper wall with its own circle,
and the walls before the entry are refitted without them. No curve ahead means the car is
in one (a straight is a curve with a huge radius).
"""

from __future__ import annotations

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
