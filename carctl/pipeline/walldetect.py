"""Wall detection (ALGORITHMS.md section 7.3): which voxel clusters are walls, which obstacles.

The car always drives between two walls, so the left wall is the cluster reaching farthest
left right beside the car (the largest +y among voxels with 0 <= x <= ``wall_search_radius``)
and the right wall mirrored. DBSCAN often cuts a wall into pieces (a gap, a dark section,
a door), so further clusters that lie on a wall's circle join that wall ("circle
prediction"); what is left is an obstacle unless it is too big to be one.

DBSCAN also merges an obstacle touching a wall into the wall. Such a box is a bump toward
the car with the wall continuing straight on both sides of it; those voxels are split off
as an obstacle. A corner is not a bump: its two flanks are not on one line, so it stays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from carctl.messages import FloatArray
from carctl.params import WallDetectionParams
from carctl.pipeline.circle import INVALID_CIRCLE, Circle, fit_circle
from carctl.pipeline.clusters import NOISE, dbscan
from carctl.pipeline.voxels import BoolArray, IntArray

RoleArray = npt.NDArray[np.int8]

ROLE_NOISE = 0
"""DBSCAN noise: belongs to nothing."""
ROLE_LEFT = 1
ROLE_RIGHT = 2
ROLE_OBSTACLE = 3
ROLE_ON_WALL = 4
"""On a wall circle, so not an obstacle, but not joined (``use_prediction_for_walls`` off)."""
ROLE_WALL_PIECE = 5
"""Too big for an obstacle (``max_obstacle_size``): a piece of wall that did not join."""

FLANK_LENGTH = 1.0
"""Length of wall each side of a bump that must be straight for the bump to be an obstacle."""
MIN_FLANK_VOXELS = 2
"""Voxels needed on each side of a bump to judge that the wall runs on past it."""


@dataclass(frozen=True)
class Wall:
    """One wall: its voxel centres ordered by angle (right to left) and its circle."""

    x: FloatArray
    y: FloatArray
    circle: Circle

    @property
    def n(self) -> int:
        return int(self.x.shape[0])


NO_WALL = Wall(np.empty(0, dtype=np.float64), np.empty(0, dtype=np.float64), INVALID_CIRCLE)


@dataclass(frozen=True)
class Obstacle:
    """An obstacle in the car frame: bounding box of its voxels (edges, not centres)."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float
    x: FloatArray
    y: FloatArray

    @property
    def cx(self) -> float:
        return 0.5 * (self.x_min + self.x_max)

    @property
    def cy(self) -> float:
        return 0.5 * (self.y_min + self.y_max)

    @property
    def size(self) -> float:
        """Diagonal of the bounding box, what ``max_obstacle_size`` limits."""
        return math.hypot(self.x_max - self.x_min, self.y_max - self.y_min)

    def as_dict(self) -> dict[str, float]:
        return {
            "cx": self.cx,
            "cy": self.cy,
            "x_min": self.x_min,
            "x_max": self.x_max,
            "y_min": self.y_min,
            "y_max": self.y_max,
        }


@dataclass(frozen=True)
class WallDetection:
    """Both walls, the obstacles, and one role (``ROLE_*``) per voxel for the HUD."""

    left: Wall
    right: Wall
    obstacles: tuple[Obstacle, ...]
    roles: RoleArray


def _obstacle(x: FloatArray, y: FloatArray, half: float) -> Obstacle:
    return Obstacle(
        float(x.min()) - half,
        float(x.max()) + half,
        float(y.min()) - half,
        float(y.max()) + half,
        x,
        y,
    )


def _circle_distance(x: FloatArray, y: FloatArray, c: Circle) -> FloatArray:
    return np.abs(np.hypot(x - c.cx, y - c.cy) - c.r)


def _pick_walls(x: FloatArray, y: FloatArray, labels: IntArray, radius: float) -> tuple[int, int]:
    """Labels of the left and right wall clusters (``NOISE`` where none is beside the car)."""
    window = (labels != NOISE) & (x >= 0.0) & (x <= radius)
    left = right = NOISE
    left_y = right_y = 0.0
    on_left = np.flatnonzero(window & (y > 0.0))
    if on_left.shape[0]:
        i = int(on_left[np.argmax(y[on_left])])
        left, left_y = int(labels[i]), float(y[i])
    on_right = np.flatnonzero(window & (y < 0.0))
    if on_right.shape[0]:
        i = int(on_right[np.argmin(y[on_right])])
        right, right_y = int(labels[i]), float(y[i])
    if left == right and left != NOISE:  # one cluster wraps around in front of the car
        if left_y <= -right_y:
            right = NOISE
        else:
            left = NOISE
    return left, right


def _straight_flanks(fx: FloatArray, fy: FloatArray, tolerance: float) -> bool:
    """True when the flank voxels lie on one line (principal axis) within ``tolerance``."""
    dx, dy = fx - fx.mean(), fy - fy.mean()
    cov = np.array([[dx @ dx, dx @ dy], [dx @ dy, dy @ dy]]) / fx.shape[0]
    smallest = float(np.linalg.eigvalsh(cov)[0])
    return math.sqrt(max(smallest, 0.0)) <= tolerance


def _bumps(x: FloatArray, y: FloatArray, circle: Circle, params: WallDetectionParams) -> BoolArray:
    """Voxels of one wall (ordered by angle) that form an obstacle standing against it."""
    depth = params.obstacle_wall_distance
    n = int(x.shape[0])
    out = np.zeros(n, dtype=np.bool_)
    if depth <= 0.0 or not circle.valid or n < 2 * MIN_FLANK_VOXELS + 1:
        return out
    signed = np.hypot(x - circle.cx, y - circle.cy) - circle.r
    car_side = 1.0 if math.hypot(circle.cx, circle.cy) > circle.r else -1.0
    inlier = np.abs(signed) <= depth
    if 3 <= int(inlier.sum()) < n:  # refit without the bump so it cannot pull the circle
        circle = fit_circle(x[inlier], y[inlier])
        if not circle.valid:
            return out
        signed = np.hypot(x - circle.cx, y - circle.cy) - circle.r
        inlier = np.abs(signed) <= depth
    inward = signed * car_side > depth
    if not bool(inward.any()):
        return out
    # Runs of consecutive inward voxels along the wall.
    edges = np.diff(np.concatenate(([0], inward.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    for s, e in zip(starts.tolist(), ends.tolist(), strict=True):
        gx, gy = x[s:e], y[s:e]
        bump = _obstacle(gx, gy, 0.0)
        if bump.size > params.max_obstacle_size:
            continue
        near = np.hypot(x - bump.cx, y - bump.cy) <= FLANK_LENGTH + 0.5 * bump.size
        before = np.flatnonzero(near[:s] & inlier[:s])
        after = e + np.flatnonzero(near[e:] & inlier[e:])
        if before.shape[0] < MIN_FLANK_VOXELS or after.shape[0] < MIN_FLANK_VOXELS:
            continue
        flanks = np.concatenate((before, after))
        if _straight_flanks(x[flanks], y[flanks], 0.5 * depth):
            out[s:e] = True
    return out


def _order(x: FloatArray, y: FloatArray) -> IntArray:
    return np.argsort(np.arctan2(y, x), kind="stable").astype(np.int64)


def detect_walls(
    x: FloatArray,
    y: FloatArray,
    labels: IntArray,
    params: WallDetectionParams,
    voxel_size: float = 0.0,
    eps: float = 0.5,
) -> WallDetection:
    """Classify the clusters of the voxels (centres ``x``, ``y``, DBSCAN ``labels``).

    ``voxel_size`` widens obstacle boxes from voxel centres to voxel edges; ``eps`` (the
    clustering radius) splits voxels cut out of a wall into separate obstacles.
    """
    n = int(x.shape[0])
    roles = np.zeros(n, dtype=np.int8)
    if n == 0:
        return WallDetection(NO_WALL, NO_WALL, (), roles)
    left, right = _pick_walls(x, y, labels, params.wall_search_radius)
    member = {ROLE_LEFT: labels == left, ROLE_RIGHT: labels == right}
    for role, label in ((ROLE_LEFT, left), (ROLE_RIGHT, right)):
        if label == NOISE:
            member[role] = np.zeros(n, dtype=np.bool_)
    circles = {r: fit_circle(x[m], y[m]) for r, m in member.items()}
    others = [int(c) for c in np.unique(labels) if c not in (NOISE, left, right)]
    # Nearest clusters first, so a wall grows outward and each join refines its circle.
    others.sort(key=lambda c: float(np.min(np.hypot(x[labels == c], y[labels == c]))))
    obstacle_masks: list[BoolArray] = []
    predict = params.use_prediction_for_walls or params.use_prediction_for_obstacles
    thr = params.distance_from_circle_threshold
    for c in others:
        m = labels == c
        side = ROLE_OBSTACLE
        if predict:
            counts = {
                r: int((_circle_distance(x[m], y[m], circ) <= thr).sum()) if circ.valid else 0
                for r, circ in circles.items()
            }
            n_left, n_right = counts[ROLE_LEFT], counts[ROLE_RIGHT]
            confidence = abs(1.0 - (n_left + 1.0) / (n_right + 1.0))
            best = ROLE_LEFT if n_left > n_right else ROLE_RIGHT
            if counts[best] >= params.regression_minimum_score and (
                confidence > params.minimum_confidence
            ):
                side = best
        if side == ROLE_OBSTACLE:
            obstacle_masks.append(m)
        elif params.use_prediction_for_walls:
            member[side] = member[side] | m
            circles[side] = fit_circle(x[member[side]], y[member[side]])
        else:
            roles[m] = ROLE_ON_WALL
    walls: dict[int, Wall] = {}
    for role in (ROLE_LEFT, ROLE_RIGHT):
        idx = np.flatnonzero(member[role])
        idx = idx[_order(x[idx], y[idx])]
        bump = _bumps(x[idx], y[idx], circles[role], params)
        if bool(bump.any()):
            obstacle_masks.extend(_split(idx[bump], x, y, eps, n))
            idx = idx[~bump]
            circles[role] = fit_circle(x[idx], y[idx])
        roles[idx] = role
        walls[role] = Wall(x[idx], y[idx], circles[role]) if idx.shape[0] else NO_WALL
    obstacles: list[Obstacle] = []
    half = 0.5 * voxel_size
    for m in obstacle_masks:
        ob = _obstacle(x[m], y[m], half)
        if ob.size > params.max_obstacle_size:
            roles[m] = ROLE_WALL_PIECE
        else:
            roles[m] = ROLE_OBSTACLE
            obstacles.append(ob)
    obstacles.sort(key=lambda o: math.hypot(o.cx, o.cy))
    return WallDetection(walls[ROLE_LEFT], walls[ROLE_RIGHT], tuple(obstacles), roles)


def _split(idx: IntArray, x: FloatArray, y: FloatArray, eps: float, n: int) -> list[BoolArray]:
    """Voxels cut from a wall, as one mask per group of voxels chained within ``eps``."""
    sub = dbscan(np.column_stack((x[idx], y[idx])), eps, 1)
    out: list[BoolArray] = []
    for c in range(int(sub.max()) + 1 if sub.shape[0] else 0):
        m = np.zeros(n, dtype=np.bool_)
        m[idx[sub == c]] = True
        out.append(m)
    return out
