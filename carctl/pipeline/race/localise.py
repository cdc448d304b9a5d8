"""Pose in the map at every scan, with a confidence, and the search that finds it again.

Tracking: the pose predicted by odometry seeds a point-to-line match of the scan against
the map's nearest-wall field (:class:`~carctl.pipeline.race.gridmap.WallField`), tied
weakly to the prediction so a featureless straight keeps the odometry's position along it.
The confidence is the share of the scan's points that land on a mapped wall, their
residual and the smallest eigenvalue of the match's information; a box that is not in the
map lowers the first a little, a kidnap or the wrong map drops it at once.

Relocalisation: a correlative search (Olson) scores every pose of a window (a grid of
positions × headings) by the mean likelihood of the scan's points in the map, on a coarse
grid first, then refines the best few by matching.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from carctl.messages import FloatArray
from carctl.pipeline.race import se2
from carctl.pipeline.race.gridmap import WallField
from carctl.pipeline.race.scanmatch import Match, align

TRACK_GATES = (0.3, 0.15, 0.1, 0.1)
"""m: pairing gates of the tracking match's steps (the prior is a scan's odometry off)."""

PRIOR_WEIGHT = 0.02
"""Pull toward the odometry prediction, per unit of the scan's summed weights."""


@dataclass(frozen=True)
class Confidence:
    """Thresholds a match must pass to be trusted."""

    min_inliers: float = 0.6
    max_rms: float = 0.05  # m
    min_eigen: float = 0.0  # 1/m²: 0 = a corridor is fine (odometry holds it)
    max_jump: float = 0.5  # m: a correction beyond this is a different place, not a fix

    def judge(self, match: Match, prior: FloatArray) -> bool:
        jump = float(np.hypot(*(match.pose[:2] - prior[:2])))
        return match.trusted(self.min_inliers, self.max_rms, self.min_eigen) and (
            jump <= self.max_jump
        )


@dataclass(frozen=True)
class Fix:
    """One scan's localisation."""

    match: Match
    trusted: bool

    @property
    def pose(self) -> FloatArray:
        return self.match.pose


def track(field: WallField, points: FloatArray, prior: FloatArray, conf: Confidence) -> Fix:
    """Match one scan (sensor-frame points) against the map from the predicted pose."""
    m = align(points, field, prior, gates=TRACK_GATES, prior_weight=PRIOR_WEIGHT)
    return Fix(m, conf.judge(m, prior))


@dataclass(frozen=True)
class Window:
    """The poses the correlative search tries around a centre."""

    half_xy: float = 2.5  # m
    step_xy: float = 0.1  # m
    half_theta: float = math.radians(20.0)
    step_theta: float = math.radians(2.0)


class Relocaliser:
    """Correlative search over a window, on a blurred likelihood field of the map."""

    SIGMA = 0.1  # m, width of the likelihood around a wall
    POINTS = 90  # scan points scored per pose
    REFINE = 5  # best candidates refined by matching

    def __init__(self, field: WallField) -> None:
        self.field = field
        like = field.likelihood(self.SIGMA)
        # Blurred by a cell's worth so a pose between two grid steps still scores.
        self.score = ndimage.maximum_filter(like, size=3)

    def search_along(
        self, points: FloatArray, centre: FloatArray, half: float, step: float
    ) -> Match | None:
        """The best pose on the line through ``centre`` along its heading (± ``half`` m
        every ``step``), refined by matching: where a car moved along a featureless
        straight really is (sideways and in heading the scan pins it anyway)."""
        if len(points) < 20:
            return None
        pick = np.linspace(0, len(points) - 1, min(self.POINTS, len(points))).astype(int)
        c, s = math.cos(centre[2]), math.sin(centre[2])
        wx = c * points[pick, 0] - s * points[pick, 1] + centre[0]
        wy = s * points[pick, 0] + c * points[pick, 1] + centre[1]
        offsets = np.arange(-half, half + 1e-9, step)
        spec = self.field.spec
        col = np.floor((wx[None, :] + c * offsets[:, None] - spec.origin_x) / spec.resolution)
        row = np.floor((wy[None, :] + s * offsets[:, None] - spec.origin_y) / spec.resolution)
        ci = np.clip(col.astype(np.int64), 0, spec.width - 1)
        ri = np.clip(row.astype(np.int64), 0, spec.height - 1)
        scores = self.score[ri, ci].mean(axis=1)
        # The far end of a straight moves the score only a little, and the best scores lie
        # together: refine the best of each metre.
        bins = np.floor((offsets + half) / 1.0).astype(np.int64)
        picks = [int(np.flatnonzero(bins == b)[np.argmax(scores[bins == b])]) for b in set(bins)]
        refined: Match | None = None
        for k in picks:
            guess = se2.pose(centre[0] + c * offsets[k], centre[1] + s * offsets[k], centre[2])
            m = align(points, self.field, guess)
            if refined is None or (m.inliers, -m.rms) > (refined.inliers, -refined.rms):
                refined = m
        return refined

    def search(self, points: FloatArray, centre: FloatArray, window: Window) -> Match | None:
        """The best pose in ``window`` around ``centre`` for these sensor-frame points."""
        if len(points) < 20:
            return None
        pick = np.linspace(0, len(points) - 1, min(self.POINTS, len(points))).astype(int)
        pts = points[pick]
        spec = self.field.spec
        offsets = np.arange(-window.half_xy, window.half_xy + 1e-9, window.step_xy)
        headings = np.arange(-window.half_theta, window.half_theta + 1e-9, window.step_theta)
        ox, oy = np.meshgrid(offsets, offsets, indexing="ij")
        ox, oy = ox.ravel(), oy.ravel()
        best: list[tuple[float, FloatArray]] = []
        for dth in headings:
            th = centre[2] + dth
            c, s = math.cos(th), math.sin(th)
            wx = c * pts[:, 0] - s * pts[:, 1] + centre[0]
            wy = s * pts[:, 0] + c * pts[:, 1] + centre[1]
            col = np.floor((wx[None, :] + ox[:, None] - spec.origin_x) / spec.resolution)
            row = np.floor((wy[None, :] + oy[:, None] - spec.origin_y) / spec.resolution)
            ci = np.clip(col.astype(np.int64), 0, spec.width - 1)
            ri = np.clip(row.astype(np.int64), 0, spec.height - 1)
            sc = self.score[ri, ci].mean(axis=1)
            top = np.argsort(sc)[-self.REFINE :]
            for k in top:
                best.append((float(sc[k]), se2.pose(centre[0] + ox[k], centre[1] + oy[k], th)))
        best.sort(key=lambda t: -t[0])
        refined: Match | None = None
        for _, guess in best[: self.REFINE]:
            m = align(points, self.field, guess)
            if refined is None or (m.inliers, -m.rms) > (refined.inliers, -refined.rms):
                refined = m
        return refined
