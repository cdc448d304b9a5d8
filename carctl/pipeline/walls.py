"""Left/right wall split at the largest gap between neighbouring points (WF5 step 2).

The scan sweeps from the right wall to the left wall, so one jump separates them. A raw
"largest gap" is fooled by a long straight: far along a wall the beams graze it and
neighbouring returns lie metres apart, more than the jump between the walls. A gap is
therefore scored by how much it exceeds its neighbours (a wall's grazing spacing grows
smoothly, an occlusion edge does not); when no gap stands out, the walls meet at the
vanishing point and the split is at the farthest return.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from carctl.messages import FloatArray
from carctl.pipeline.points import Points

MAX_TRACK_GAP = 6.0
"""Gaps wider than a sensible track width are open space, not the space between walls."""

MIN_EDGE = 0.2
"""How far (m) a gap must exceed its neighbours to count as an edge between walls."""

MIN_EDGE_AHEAD = 0.25
"""m ahead of the LiDAR at least one end of a candidate edge must lie. An edge beside or
behind the car is the far side of a divider's end seen round it, just after a U round a
thin divider (``hairpin:R`` tracks): split there, the divider joined the right wall and
the far leg's wall behind became the left one, and WF5 steered into the divider."""


@dataclass(frozen=True)
class Walls:
    """Points of the right and left wall, each ordered by beam angle."""

    left_x: FloatArray
    left_y: FloatArray
    right_x: FloatArray
    right_y: FloatArray


FAR_SIDE_GAP = 1.5
"""m: the rules below judge only gaps wider than this. Past a divider's end the gap to
the other leg's wall is 2 m and more; the one between a box and the wall behind it is
narrower, and the obstacle scenes (their recorded crashes, the recovery's three tries)
keep the split they had."""

WRONG_SIDE_ANGLE = math.radians(40.0)
"""Bearing beyond which an edge's near end lies on the other wall's side: the right wall's
corner more than 40° to the left of the heading (a car heading into the right wall), or
mirrored. Just past a divider's end it is 47–83°; a 0.3 m margin across the axis instead
cut chicanes wrongly (Budapest crashed)."""

WRONG_SIDE_RANGE = 2.5
"""m: only a near end this close counts as on the wrong side (past a divider's end it is
1.2–1.4 m away); farther corners at such bearings are seen across a bend and split well."""


def split_index(points: Points, detection_range_deg: float) -> int:
    """Index of the first left-wall point: points before it form the right wall.

    Returns 0 (all left) or ``points.size`` (all right) when one wall alone is visible.
    """
    n = points.size
    if n < 2:
        return 0 if n and points.angles[0] > 0.0 else n
    half = math.radians(detection_range_deg) / 2.0
    x, y, angles = points.x, points.y, points.angles
    gaps = np.hypot(x[1:] - x[:-1], y[1:] - y[:-1])
    in_window = np.abs(angles) <= half
    candidate = in_window[:-1] & in_window[1:] & (gaps <= MAX_TRACK_GAP)
    # A gap this wide opens onto another part of the track (the other leg past a divider's
    # end), not onto a wall just behind a box: only such a gap is judged by the two rules
    # of :func:`_far_side_edge`. There are a few per scan, so they are judged one by one.
    for j in np.flatnonzero(candidate & (gaps > FAR_SIDE_GAP)).tolist():
        if not _far_side_edge(points, j):
            candidate[j] = False
    if not candidate.any():
        return _one_side(points)
    neighbour = np.zeros_like(gaps)
    neighbour[1:] = gaps[:-1]
    np.maximum(neighbour[:-1], gaps[1:], out=neighbour[:-1])
    score = np.where(candidate, gaps - 2.0 * neighbour, -np.inf)
    best = int(np.argmax(score))
    if score[best] >= MIN_EDGE:
        return best + 1
    # No edge: the walls meet far ahead; split at the farthest return in the window.
    idx = np.flatnonzero(candidate)
    window = np.concatenate([idx, idx[-1:] + 1])
    far = int(window[int(np.argmax(points.ranges[window]))])
    return far if points.angles[far] > 0.0 else far + 1


def _far_side_edge(points: Points, j: int) -> bool:
    """Whether the wide gap from point ``j`` to ``j + 1`` may be the edge between the
    walls: one end ahead of the LiDAR, and its near end, a corner of the wall on its own
    side, not well off to the other side. The near end comes first in the sweep when it
    is the right wall's corner and last when it is the left one's; one first in the sweep
    but well off to the car's left is the left wall's end hiding what lies beyond it (a
    divider's end, the other leg behind it), and mirrored."""
    x, a, r = points.x, points.angles, points.ranges
    if not (x[j] > MIN_EDGE_AHEAD or x[j + 1] > MIN_EDGE_AHEAD):
        return False
    near_first = r[j] < r[j + 1]
    wrong = a[j] > WRONG_SIDE_ANGLE if near_first else a[j + 1] < -WRONG_SIDE_ANGLE
    return not bool(wrong and min(float(r[j]), float(r[j + 1])) < WRONG_SIDE_RANGE)


def _one_side(points: Points) -> int:
    """With no usable gap, all points belong to the wall on the side most of them are."""
    return 0 if float(np.median(points.angles)) > 0.0 else points.size


def split_walls(points: Points, detection_range_deg: float) -> Walls:
    """Right wall = points before the split, left wall = the rest."""
    k = split_index(points, detection_range_deg)
    return Walls(points.x[k:], points.y[k:], points.x[:k], points.y[:k])
