"""Wall detection (docs/algorithms.md#wall-detection): which voxel clusters are walls,
which obstacles.

The car always drives between two walls, so the left wall is the cluster reaching farthest
left right beside the car (the largest +y among voxels with 0 <= x <= ``wall_search_radius``)
and the right wall mirrored. DBSCAN often cuts a wall into pieces (a gap, a dark section,
a door), so further clusters that lie on a wall's circle join that wall ("circle
prediction"); what is left is an obstacle unless it is too big to be one.

DBSCAN also merges an obstacle touching a wall into the wall. Such a box is a bump toward
the car with the wall continuing straight on both sides of it; those voxels are split off
as an obstacle. A corner is not a bump: its two flanks are not on one line, so it stays.

A wall is a few dozen voxels, so numpy's per-call overhead is most of the cost here: the
code calls the array methods (``a.argsort()``, ``a.nonzero()[0]``) and ``np.count_nonzero``
rather than the ``np.`` functions that wrap them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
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
ROLE_OUTSIDE = 6
"""Behind a wall as seen from the car (reflections, the next straight): off the track."""

FLANK_VOXELS = 3
"""Wall voxels taken each side of a bump to judge whether the wall runs on straight past it."""
MIN_FLANK_VOXELS = 2
"""Fewer voxels than this on either side: the wall may end there, the bump stays wall."""
FLANK_GAP = 4.0
"""Farthest a flank voxel may be from the bump (the box's shadow hides the wall behind it)."""
BUMP_DENSITY = 0.3
"""Least points per voxel of a bump, relative to the wall beside it."""
NEIGHBOUR = 1.5
"""Voxel edges within which noise voxels chain into one small object, whatever DBSCAN's
radius: diagonal neighbours (1.41 edges apart) touch."""
TRIM_ROUNDS = 2
"""Refits of the trimmed wall circle."""
TRIM_KEEP = 0.8
"""Share of a wall's voxels the trimmed circle is fitted to: obstacles are the minority."""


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


def _count_near(x: FloatArray, y: FloatArray, c: Circle, thr: float) -> int:
    """How many points lie within ``thr`` of the circle line; none near an invalid circle."""
    if not c.valid:
        return 0
    return int(np.count_nonzero(_circle_distance(x, y, c) <= thr))


def _trimmed_circle(x: FloatArray, y: FloatArray) -> tuple[Circle, Circle]:
    """Circle of the wall's majority: an obstacle standing against the wall cannot pull it.

    Trimmed least squares: refit on the ``TRIM_KEEP`` share of voxels nearest the previous
    circle, ``TRIM_ROUNDS`` times. The circle prediction and bump detection use it; the
    wall's reported circle is the plain Hyper fit of its final voxels. Returns (plain,
    trimmed), the plain fit being the first round.
    """
    plain = circle = fit_circle(x, y)
    keep = int(TRIM_KEEP * x.shape[0])
    if keep < 3:
        return plain, circle
    for _ in range(TRIM_ROUNDS):
        if not circle.valid:
            break
        nearest = _circle_distance(x, y, circle).argsort(kind="stable")[:keep]
        circle = fit_circle(x[nearest], y[nearest])
    return plain, circle


def _outermost(
    y: FloatArray, labels: IntArray, candidates: BoolArray, sign: float
) -> tuple[int, float]:
    """Label of the cluster reaching farthest to one side (``sign`` +1 left, -1 right) among
    the ``candidates`` (clustered voxels on that side), and how far it reaches; (``NOISE``,
    0) when there are none."""
    idx = candidates.nonzero()[0]
    if idx.shape[0] == 0:
        return NOISE, 0.0
    i = int(idx[(sign * y[idx]).argmax()])
    return int(labels[i]), float(sign * y[i])


def _pick_walls(x: FloatArray, y: FloatArray, labels: IntArray, radius: float) -> tuple[int, int]:
    """Labels of the left and right wall clusters (``NOISE`` where none is beside the car).

    A side with no cluster just ahead takes the one reaching farthest that way within
    ``radius`` behind the LiDAR as well: at the apex of a hairpin the inner wall turns
    away right beside the car, and what lies ahead on that side is the outer wall wrapping
    round in front, already the other side's wall.
    """
    clustered = labels != NOISE
    on_left, on_right = clustered & (y > 0.0), clustered & (y < 0.0)
    ahead = (x >= 0.0) & (x <= radius)
    left, left_y = _outermost(y, labels, ahead & on_left, 1.0)
    right, right_y = _outermost(y, labels, ahead & on_right, -1.0)
    if left == right and left != NOISE:  # one cluster wraps around in front of the car
        if left_y <= right_y:
            right = NOISE
        else:
            left = NOISE
    beside = np.abs(x) <= radius
    if left == NOISE:
        left, _ = _outermost(y, labels, beside & on_left & (labels != right), 1.0)
    if right == NOISE:
        right, _ = _outermost(y, labels, beside & on_right & (labels != left), -1.0)
    return left, right


def _stands_off_line(
    fx: FloatArray, fy: FloatArray, bx: FloatArray, by: FloatArray, depth: float
) -> bool:
    """True when the flanks lie on one line and the bump stands off it toward the car.

    Principal axis of the flank voxels; their spread across it must stay within half of
    ``depth`` (the two legs of a corner fail this), and the bump's farthest voxel must lie
    more than ``depth`` from the line on the car's side.
    """
    mx, my = float(fx.mean()), float(fy.mean())
    dx, dy = fx - mx, fy - my
    sxx, syy, sxy = float(dx @ dx), float(dy @ dy), float(dx @ dy)
    theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    nx, ny = -math.sin(theta), math.cos(theta)
    if nx * (0.0 - mx) + ny * (0.0 - my) < 0.0:  # normal toward the car
        nx, ny = -nx, -ny
    spread = dx * nx + dy * ny
    if float(np.sqrt(np.mean(spread * spread))) > 0.5 * depth:
        return False
    off = (bx - mx) * nx + (by - my) * ny
    return float(off.max()) > depth


def _bumps(
    x: FloatArray,
    y: FloatArray,
    counts: FloatArray,
    circle: Circle,
    params: WallDetectionParams,
    min_voxels: int,
) -> BoolArray:
    """Voxels of one wall (ordered by angle) that form an obstacle standing against it.

    A bump is a run of voxels reaching more than ``obstacle_wall_distance`` inside the
    (trimmed) wall circle toward the car, up to the voxels back on the wall (within half
    that distance) on both sides, which must lie on one straight line. The line
    test keeps corners: the two legs of an L are not collinear. A bump needs
    ``min_voxels`` voxels as dense as ``BUMP_DENSITY`` of its flanks (points per voxel):
    spurious returns next to a wall are single points, an obstacle's face is about as
    dense as the wall beside it. Obstacles against a
    tightly curved wall stay part of it (the car keeps clear of wall points anyway).
    """
    depth = params.obstacle_wall_distance
    n = int(x.shape[0])
    out = np.zeros(n, dtype=np.bool_)
    if depth <= 0.0 or n < 2 * MIN_FLANK_VOXELS + 1 or not circle.valid:
        return out
    signed = np.hypot(x - circle.cx, y - circle.cy) - circle.r
    car_side = 1.0 if math.hypot(circle.cx, circle.cy) > circle.r else -1.0
    inward = signed * car_side > depth
    if not bool(inward.any()):
        return out
    on_wall = np.abs(signed) <= 0.5 * depth
    # Runs of consecutive inward voxels along the wall: the padded mask flips at a run's
    # start and after its end, alternately.
    padded = np.zeros(n + 2, dtype=np.bool_)
    padded[1:-1] = inward
    flips = (padded[1:] != padded[:-1]).nonzero()[0].tolist()
    for s0, e0 in zip(flips[::2], flips[1::2], strict=True):
        # The bump reaches out to the wall on both sides (its faces toward the wall).
        s, e = s0, e0
        while s > 0 and not on_wall[s - 1]:
            s -= 1
        while e < n and not on_wall[e]:
            e += 1
        # The tests have no side effects: the cheapest go first.
        if e - s < min_voxels or out[s:e].any():
            continue
        before = on_wall[:s].nonzero()[0][-FLANK_VOXELS:]
        after = e + on_wall[e:].nonzero()[0][:FLANK_VOXELS]
        if before.shape[0] < MIN_FLANK_VOXELS or after.shape[0] < MIN_FLANK_VOXELS:
            continue
        bump = _obstacle(x[s:e], y[s:e], 0.0)
        if bump.size > params.max_obstacle_size:
            continue
        flanks = np.concatenate((before, after))
        if counts[s:e].mean() < BUMP_DENSITY * counts[flanks].mean():
            continue
        near_before = float(np.hypot(x[before[-1]] - x[s], y[before[-1]] - y[s]))
        near_after = float(np.hypot(x[after[0]] - x[e - 1], y[after[0]] - y[e - 1]))
        if max(near_before, near_after) > FLANK_GAP:
            continue
        if _stands_off_line(x[flanks], y[flanks], x[s:e], y[s:e], depth):
            out[s:e] = True
    return out


def _sight(wall: Wall) -> tuple[FloatArray, FloatArray]:
    """Bearing and range of each voxel of ``wall``, what ``_behind`` tests obstacles
    against (once per wall, not once per obstacle)."""
    return np.arctan2(wall.y, wall.x), np.hypot(wall.x, wall.y)


def _behind(ob: Obstacle, sight: tuple[FloatArray, FloatArray], margin: float) -> bool:
    """True when the wall runs past both sides of the obstacle's bearing, nearer the car.

    ``sight`` is the wall's ``_sight``. The wall's range is interpolated over bearing
    between its voxels, so a reflective section (whose own beams come back long) still
    hides what appears behind it. An obstacle at a bearing the wall does not cover, such
    as just past a curve entry, is never behind it.
    """
    angles, ranges = sight
    if angles.shape[0] < 2:
        return False
    bearing = math.atan2(ob.cy, ob.cx)
    if not float(angles[0]) < bearing < float(angles[-1]):
        return False
    wall_range = float(np.interp(bearing, angles, ranges))
    return math.hypot(ob.cx, ob.cy) > wall_range + margin


def _order(x: FloatArray, y: FloatArray) -> IntArray:
    return np.arctan2(y, x).argsort(kind="stable")


def detect_walls(
    x: FloatArray,
    y: FloatArray,
    labels: IntArray,
    params: WallDetectionParams,
    voxel_size: float = 0.0,
    eps: float = 0.5,
    counts: IntArray | None = None,
    min_points: int = 3,
) -> WallDetection:
    """Classify the clusters of the voxels (centres ``x``, ``y``, DBSCAN ``labels``).

    ``voxel_size`` widens obstacle boxes from voxel centres to voxel edges; ``eps`` and
    ``min_points`` (the clustering's) split voxels cut out of a wall into obstacles;
    ``counts`` (points per voxel, all equal when None) tells a bump or a small object from
    spurious returns.
    """
    density = np.ones(x.shape[0]) if counts is None else counts.astype(np.float64)
    n = int(x.shape[0])
    roles = np.zeros(n, dtype=np.int8)
    if n == 0:
        return WallDetection(NO_WALL, NO_WALL, (), roles)
    left, right = _pick_walls(x, y, labels, params.wall_search_radius)
    member = {ROLE_LEFT: labels == left, ROLE_RIGHT: labels == right}
    for role, label in ((ROLE_LEFT, left), (ROLE_RIGHT, right)):
        if label == NOISE:
            member[role] = np.zeros(n, dtype=np.bool_)
    # Trimmed circles: an obstacle standing against a wall must not stop the prediction.
    fits = {r: _trimmed_circle(x[m], y[m]) for r, m in member.items()}
    plain = {r: f[0] for r, f in fits.items()}
    circles = {r: f[1] for r, f in fits.items()}
    # DBSCAN numbers its clusters 0..k-1 without gaps: every label in the range is there.
    others = [labels == c for c in range(int(labels.max()) + 1) if c not in (left, right)]
    link = max(eps, NEIGHBOUR * voxel_size)
    others.extend(_small_objects(x, y, labels, density, link, params.small_object_min_returns))
    # Nearest clusters first, so a wall grows outward and each join refines its circle.
    reach = np.hypot(x, y)
    others.sort(key=lambda m: float(reach[m].min()))
    obstacle_masks: list[BoolArray] = []
    predict = params.use_prediction_for_walls or params.use_prediction_for_obstacles
    thr = params.distance_from_circle_threshold
    for m in others:
        side = ROLE_OBSTACLE
        if predict:
            xm, ym = x[m], y[m]
            on_circle = {r: _count_near(xm, ym, circ, thr) for r, circ in circles.items()}
            n_left, n_right = on_circle[ROLE_LEFT], on_circle[ROLE_RIGHT]
            confidence = abs(1.0 - (n_left + 1.0) / (n_right + 1.0))
            best = ROLE_LEFT if n_left > n_right else ROLE_RIGHT
            if on_circle[best] >= params.regression_minimum_score and (
                confidence > params.minimum_confidence
            ):
                side = best
        if side == ROLE_OBSTACLE:
            obstacle_masks.append(m)
        elif params.use_prediction_for_walls:
            member[side] = member[side] | m
            plain[side], circles[side] = _trimmed_circle(x[member[side]], y[member[side]])
        else:
            roles[m] = ROLE_ON_WALL
    walls: dict[int, Wall] = {}
    for role in (ROLE_LEFT, ROLE_RIGHT):
        idx = member[role].nonzero()[0]
        idx = idx[_order(x[idx], y[idx])]
        wx, wy = x[idx], y[idx]
        bump = _bumps(wx, wy, density[idx], circles[role], params, min_points)
        if bool(bump.any()):
            obstacle_masks.extend(_split(idx[bump], x, y, eps, n))
            idx = idx[~bump]
            wx, wy = x[idx], y[idx]
            plain[role] = fit_circle(wx, wy)
        roles[idx] = role
        walls[role] = Wall(wx, wy, plain[role]) if idx.shape[0] else NO_WALL
    obstacles: list[Obstacle] = []
    half = 0.5 * voxel_size
    sights = [_sight(w) for w in walls.values()] if obstacle_masks else []
    for m in obstacle_masks:
        ob = _obstacle(x[m], y[m], half)
        if ob.size > params.max_obstacle_size:
            roles[m] = ROLE_WALL_PIECE
        elif any(_behind(ob, sight, thr) for sight in sights):
            roles[m] = ROLE_OUTSIDE
        else:
            roles[m] = ROLE_OBSTACLE
            obstacles.append(ob)
    obstacles.sort(key=lambda o: math.hypot(o.cx, o.cy))
    return WallDetection(walls[ROLE_LEFT], walls[ROLE_RIGHT], tuple(obstacles), roles)


def _small_objects(
    x: FloatArray,
    y: FloatArray,
    labels: IntArray,
    density: FloatArray,
    link: float,
    min_returns: int,
) -> list[BoolArray]:
    """Noise voxels that are an object too small for DBSCAN, one mask per object.

    DBSCAN counts voxels, and a 0.3 m box face seen square-on fills only two 0.15 m voxels,
    so it is noise to a three-voxel minimum and the car would not see the box until it
    turns. Its voxels are dense with returns, though, where a spurious return or a speck
    of dust is a single one: noise voxels chained within ``link`` that hold ``min_returns``
    returns together are kept as a cluster of their own (and face the same tests: on a
    wall circle, too big, behind a wall).
    """
    idx = (labels == NOISE).nonzero()[0]
    if min_returns <= 0 or idx.shape[0] == 0 or float(density[idx].sum()) < min_returns:
        return []
    chain = _chains(idx, x, y, link)
    # Most noise voxels are single specks: total the returns of every chain at once and
    # build masks for the dense ones only. Returns are whole numbers, so the totals are
    # exact whatever the order of their sums.
    returns = np.bincount(chain, weights=density[idx])
    dense = (returns >= min_returns).nonzero()[0].tolist()
    return _masks(idx, chain, dense, x.shape[0])


def _chains(idx: IntArray, x: FloatArray, y: FloatArray, eps: float) -> IntArray:
    """Group number (0, 1, ...) of each voxel ``idx``, grouping voxels chained within ``eps``."""
    return dbscan(np.column_stack((x[idx], y[idx])), eps, 1)


def _masks(idx: IntArray, group: IntArray, numbers: Iterable[int], n: int) -> list[BoolArray]:
    """One mask over all ``n`` voxels per group number in ``numbers``."""
    out: list[BoolArray] = []
    for c in numbers:
        m = np.zeros(n, dtype=np.bool_)
        m[idx[group == c]] = True
        out.append(m)
    return out


def _split(idx: IntArray, x: FloatArray, y: FloatArray, eps: float, n: int) -> list[BoolArray]:
    """Voxels cut from a wall, as one mask per group of voxels chained within ``eps``."""
    chain = _chains(idx, x, y, eps)
    return _masks(idx, chain, range(int(chain.max()) + 1 if chain.shape[0] else 0), n)
