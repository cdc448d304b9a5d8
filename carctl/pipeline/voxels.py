"""Boxing (docs/algorithms.md#boxing-voxels): LiDAR points to a scored 2-D voxel grid.

Real scans carry outliers (reflections, dust, a beam grazing an edge). Quantising the points
to a grid and counting how many fall into each cell separates dense wall returns from stray
single returns, and shrinks ~1000 points to a few hundred cells, which keeps the clustering
after it cheap. Everything here is vectorised: one sort over integer cell keys does the
counting.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from carctl.messages import FloatArray
from carctl.params import BoxingParams

IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

MIN_VOXEL_SIZE = 1e-3
"""Voxel edge used when the parameter is smaller: a zero-size grid has no cells."""


@dataclass(frozen=True)
class Voxels:
    """Occupied cells: centres in the car frame, point counts and scores (count / max count).

    Cells are ordered by their integer key (x cell, then y cell), which makes the result
    independent of point order and so reproducible for tests and the HUD.
    """

    x: FloatArray
    y: FloatArray
    counts: IntArray
    scores: FloatArray
    size: float

    @property
    def n(self) -> int:
        return int(self.x.shape[0])

    def xy(self) -> FloatArray:
        """Centres as an (n, 2) array, the layout the clustering wants."""
        return np.column_stack((self.x, self.y))


def empty_voxels(size: float) -> Voxels:
    e = np.empty(0, dtype=np.float64)
    return Voxels(e, e, np.empty(0, dtype=np.int64), e, size)


def subsample(n: int, fraction: float) -> IntArray:
    """Indices of ``round(n * fraction)`` points evenly spaced over ``n`` (deterministic).

    Evenly spaced rather than random so the same scan always gives the same voxels, and
    so the kept points cover the whole field of view.
    """
    if n <= 0 or fraction <= 0.0:
        return np.empty(0, dtype=np.int64)
    keep = min(n, max(1, round(n * fraction)))
    return (np.arange(keep, dtype=np.int64) * n) // keep


def statistical_outliers(x: FloatArray, y: FloatArray, k: int, std_ratio: float) -> BoolArray:
    """Mask of outliers as PCL's StatisticalOutlierRemoval defines them.

    For every point the mean distance to its ``k`` nearest neighbours; a point is an
    outlier when that mean exceeds the mean over all points by ``std_ratio`` standard
    deviations. Isolated returns sit far from their neighbours, wall returns do not.
    """
    n = int(x.shape[0])
    if n <= 1:
        return np.zeros(n, dtype=np.bool_)
    kk = min(k, n - 1)
    xy = np.column_stack((x, y))
    dist, _ = cKDTree(xy).query(xy, k=kk + 1)
    mean_d = np.asarray(dist, dtype=np.float64).reshape(n, kk + 1)[:, 1:].mean(axis=1)
    limit = float(mean_d.mean()) + std_ratio * float(mean_d.std())
    return np.asarray(mean_d > limit, dtype=np.bool_)


def _count_keys(keys: IntArray) -> tuple[IntArray, IntArray]:
    """Distinct ``keys`` in ascending order and how often each occurs (``keys`` not empty).

    What ``np.unique(keys, return_counts=True)`` returns, at half its cost on a scan's few
    hundred keys, where its generality (checks, flattening, NaN handling) is most of the work.
    """
    keys = np.sort(keys)
    last = np.empty(keys.shape[0], dtype=np.bool_)
    last[-1] = True
    np.not_equal(keys[1:], keys[:-1], out=last[:-1])
    ends = last.nonzero()[0]
    counts = np.empty(ends.shape[0], dtype=np.int64)
    counts[0] = ends[0] + 1
    np.subtract(ends[1:], ends[:-1], out=counts[1:])
    return keys[ends], counts


def voxelise(x: FloatArray, y: FloatArray, params: BoxingParams) -> Voxels:
    """Subsample, optionally remove statistical outliers, box and score-filter the points."""
    size = max(params.voxel_size, MIN_VOXEL_SIZE)
    idx = subsample(int(x.shape[0]), params.lidar_point_percentage)
    px, py = x[idx], y[idx]
    finite = np.isfinite(px) & np.isfinite(py)
    if not bool(finite.all()):
        px, py = px[finite], py[finite]
    if params.sor_enabled and px.shape[0] > 1:
        inlier = ~statistical_outliers(px, py, params.sor_neighbours, params.sor_std_ratio)
        px, py = px[inlier], py[inlier]
    if px.shape[0] == 0:
        return empty_voxels(size)
    ix = np.floor(px / size).astype(np.int64)
    iy = np.floor(py / size).astype(np.int64)
    x0, y0 = int(ix.min()), int(iy.min())
    span = int(iy.max()) - y0 + 1
    keys = (ix - x0) * span + (iy - y0)
    cells, counts = _count_keys(keys)
    scores = counts / float(counts.max())
    if params.filter_by_min_score_enabled:
        keep = scores >= params.filter_by_min_score
        cells, counts, scores = cells[keep], counts[keep], scores[keep]
    col, row = np.divmod(cells, span)
    cx = np.asarray((col + x0 + 0.5) * size, dtype=np.float64)
    cy = np.asarray((row + y0 + 0.5) * size, dtype=np.float64)
    return Voxels(cx, cy, counts, scores, size)


def in_voxels(v: Voxels, keep: BoolArray, x: FloatArray, y: FloatArray) -> BoolArray:
    """Mask of the points (x, y) that fall into the voxels of ``v`` selected by ``keep``.

    The cells are found as ``voxelise`` finds them (a centre lies half a cell inside its
    own), so a point maps to the voxel it was counted in.
    """
    if not bool(keep.any()) or x.shape[0] == 0:
        return np.zeros(x.shape[0], dtype=np.bool_)
    vx = np.floor(v.x[keep] / v.size).astype(np.int64)
    vy = np.floor(v.y[keep] / v.size).astype(np.int64)
    px = np.floor(x / v.size).astype(np.int64)
    py = np.floor(y / v.size).astype(np.int64)
    x0, y0 = min(int(vx.min()), int(px.min())), min(int(vy.min()), int(py.min()))
    span = max(int(vy.max()), int(py.max())) - y0 + 1
    # Membership by binary search in the sorted cell keys: what ``np.isin`` decides, at
    # half its cost for a scan's thousand points against a hundred cells.
    cells = np.sort((vx - x0) * span + (vy - y0))
    keys = (px - x0) * span + (py - y0)
    at = np.minimum(np.searchsorted(cells, keys), cells.shape[0] - 1)
    return np.asarray(cells[at] == keys, dtype=np.bool_)
