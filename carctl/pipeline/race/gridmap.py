"""The map as a grid: occupancy from scan hits, wall points, and the nearest-wall field.

Occupancy counts hits per cell (5 cm); a cell hit by enough scans is wall, and its wall
point is the mean of its hits (finer than the cell), with a normal from the wall points
around it. For localisation every cell of the grid knows its nearest wall point
(``scipy.ndimage.distance_transform_edt`` with indices), so pairing a scan point with the
wall is one array lookup, and the likelihood field for the correlative search is the
distance field pushed through a Gaussian.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage
from scipy.spatial import cKDTree

from carctl.messages import FloatArray
from carctl.pipeline.race.scanmatch import Correspondence

IntArray = npt.NDArray[np.int64]

RESOLUTION = 0.05
"""m per cell."""

MIN_HITS = 3
"""Hits that make a cell a wall: a spurious return lands in a cell once."""

PAD = 1.0
"""m of grid kept around the outermost wall point."""

FIELD_REACH = 1.0
"""m: farther from any wall than this, a cell pairs with nothing."""

NORMAL_RADIUS = 0.15
"""m: the wall points whose spread gives a wall point's normal."""


@dataclass(frozen=True)
class GridSpec:
    """Where the grid lies: the world position of cell (0, 0)'s corner, cell size, shape."""

    origin_x: float
    origin_y: float
    resolution: float
    width: int  # cells along x
    height: int  # cells along y

    @classmethod
    def around(
        cls, points: FloatArray, resolution: float = RESOLUTION, pad: float = PAD
    ) -> GridSpec:
        lo = points.min(axis=0) - pad
        hi = points.max(axis=0) + pad
        w = int(np.ceil((hi[0] - lo[0]) / resolution)) + 1
        h = int(np.ceil((hi[1] - lo[1]) / resolution)) + 1
        return cls(float(lo[0]), float(lo[1]), resolution, w, h)

    def cells(self, points: FloatArray) -> tuple[IntArray, IntArray, npt.NDArray[np.bool_]]:
        """Column, row and inside-the-grid flag of each point."""
        col = np.floor((points[:, 0] - self.origin_x) / self.resolution).astype(np.int64)
        row = np.floor((points[:, 1] - self.origin_y) / self.resolution).astype(np.int64)
        inside = (col >= 0) & (col < self.width) & (row >= 0) & (row < self.height)
        return col, row, inside

    def centres(self, col: IntArray, row: IntArray) -> FloatArray:
        out: FloatArray = np.column_stack(
            (
                self.origin_x + (col + 0.5) * self.resolution,
                self.origin_y + (row + 0.5) * self.resolution,
            )
        )
        return out


@dataclass(frozen=True)
class Occupancy:
    """Hit counts per cell and the mean hit position of each cell."""

    spec: GridSpec
    hits: npt.NDArray[np.uint16]  # (height, width)
    sum_x: FloatArray  # (height, width), summed hit x
    sum_y: FloatArray

    @classmethod
    def from_points(cls, points: FloatArray, spec: GridSpec | None = None) -> Occupancy:
        spec = spec or GridSpec.around(points)
        col, row, inside = spec.cells(points)
        flat = row[inside] * spec.width + col[inside]
        size = spec.width * spec.height
        hits = np.bincount(flat, minlength=size)
        sx = np.bincount(flat, weights=points[inside, 0], minlength=size)
        sy = np.bincount(flat, weights=points[inside, 1], minlength=size)
        shape = (spec.height, spec.width)
        return cls(
            spec,
            np.minimum(hits, 65535).astype(np.uint16).reshape(shape),
            sx.astype(np.float64).reshape(shape),
            sy.astype(np.float64).reshape(shape),
        )

    def walls(self, min_hits: int = MIN_HITS) -> npt.NDArray[np.bool_]:
        out: npt.NDArray[np.bool_] = self.hits >= min_hits
        return out

    def wall_points(self, min_hits: int = MIN_HITS) -> FloatArray:
        """One point per wall cell: the mean of its hits."""
        row, col = np.nonzero(self.walls(min_hits))
        n = self.hits[row, col].astype(np.float64)
        out: FloatArray = np.column_stack((self.sum_x[row, col] / n, self.sum_y[row, col] / n))
        return out


def wall_normals(points: FloatArray, radius: float = NORMAL_RADIUS) -> FloatArray:
    """Unit normals of wall points: the direction of least spread of their neighbours."""
    tree = cKDTree(points)
    k = min(12, len(points))
    _, idx = tree.query(points, k=k, distance_upper_bound=radius)
    n = len(points)
    safe = np.where(idx < n, idx, np.arange(n)[:, None])
    nb = points[safe]  # (n, k, 2); missing neighbours repeat the point itself
    centred = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred)
    _, vecs = np.linalg.eigh(cov)
    out: FloatArray = vecs[:, :, 0]
    return out


class WallField:
    """Nearest wall point and normal for every cell: each pairing is a lookup."""

    def __init__(self, spec: GridSpec, points: FloatArray, normals: FloatArray) -> None:
        self.spec = spec
        self.points = points
        self.normals = normals
        col, row, inside = spec.cells(points)
        seeds = np.ones((spec.height, spec.width), dtype=bool)
        seeds[row[inside], col[inside]] = False
        owner = np.full((spec.height, spec.width), -1, dtype=np.int32)
        owner[row[inside], col[inside]] = np.flatnonzero(inside).astype(np.int32)
        dist, (ir, ic) = ndimage.distance_transform_edt(seeds, return_indices=True)
        near = owner[ir, ic]
        reach = FIELD_REACH / spec.resolution
        self.nearest: npt.NDArray[np.int32] = np.where(dist <= reach, near, -1).astype(np.int32)
        self.distance: npt.NDArray[np.float32] = (dist * spec.resolution).astype(np.float32)

    def correspond(self, points: FloatArray, gate: float) -> Correspondence:
        col, row, inside = self.spec.cells(points)
        n = len(points)
        idx = np.full(n, -1, dtype=np.int64)
        idx[inside] = self.nearest[row[inside], col[inside]]
        has = idx >= 0
        safe = np.where(has, idx, 0)
        q = self.points[safe]
        d = np.linalg.norm(points - q, axis=1)
        valid = has & (d <= gate)
        return Correspondence(q, self.normals[safe], d, valid)

    def likelihood(self, sigma: float) -> npt.NDArray[np.float32]:
        """exp(−d²/2σ²) per cell: the score field of the correlative search."""
        d = self.distance
        out: npt.NDArray[np.float32] = np.exp(-0.5 * (d / np.float32(sigma)) ** 2).astype(
            np.float32
        )
        return out

    @property
    def nbytes(self) -> int:
        return int(self.nearest.nbytes + self.distance.nbytes)


def field_from_points(points: FloatArray) -> WallField:
    """The localisation field of a map given by its wall points."""
    spec = GridSpec.around(points)
    return WallField(spec, points, wall_normals(points))
