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
    """Hit counts per cell (a uint16 grid) and, for the cells that were hit only, the mean
    hit position: a 400 m track's grid has millions of cells and a few tens of thousands
    hit, so full-grid sums would be most of the map's memory."""

    spec: GridSpec
    hits: npt.NDArray[np.uint16]  # (height, width)
    cells: IntArray  # (k,) flat indices (row × width + column) of the hit cells, ascending
    mean: FloatArray  # (k, 2) mean hit position of each of those cells

    @classmethod
    def from_points(cls, points: FloatArray, spec: GridSpec | None = None) -> Occupancy:
        spec = spec or GridSpec.around(points)
        col, row, inside = spec.cells(points)
        flat = row[inside] * spec.width + col[inside]
        cells, which = np.unique(flat, return_inverse=True)
        count = np.bincount(which, minlength=len(cells))
        mean = np.column_stack(
            (
                np.bincount(which, weights=points[inside, 0], minlength=len(cells)) / count,
                np.bincount(which, weights=points[inside, 1], minlength=len(cells)) / count,
            )
        )
        return cls.from_cells(spec, cells, np.minimum(count, 65535).astype(np.uint16), mean)

    @classmethod
    def from_cells(
        cls, spec: GridSpec, cells: IntArray, hits: npt.NDArray[np.uint16], mean: FloatArray
    ) -> Occupancy:
        """From the hit cells (distinct flat indices, ascending), their counts and means."""
        grid = np.zeros(spec.width * spec.height, dtype=np.uint16)
        grid[cells] = hits
        return cls(spec, grid.reshape(spec.height, spec.width), cells, mean)

    def walls(self, min_hits: int = MIN_HITS) -> npt.NDArray[np.bool_]:
        out: npt.NDArray[np.bool_] = self.hits >= min_hits
        return out

    def wall_points(self, min_hits: int = MIN_HITS) -> FloatArray:
        """One point per wall cell: the mean of its hits (row by row, as the grid)."""
        out: FloatArray = self.mean[self.hits.ravel()[self.cells] >= min_hits]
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


TILE_ROWS = 256
"""Rows of the grid whose nearest walls are found at a time: the distance transform's
indices and distances are a few times the tile's size, never the whole grid's."""


class WallField:
    """Nearest wall point and normal for every cell: each pairing is a lookup."""

    def __init__(self, spec: GridSpec, points: FloatArray, normals: FloatArray) -> None:
        self.spec = spec
        self.points = points
        self.normals = normals
        col, row, inside = spec.cells(points)
        owner = np.full((spec.height, spec.width), -1, dtype=np.int32)
        owner[row[inside], col[inside]] = np.flatnonzero(inside).astype(np.int32)
        self.nearest: npt.NDArray[np.int32] = np.full_like(owner, -1)
        self.distance: npt.NDArray[np.float32] = np.full(owner.shape, FIELD_REACH, np.float32)
        # A wall within the reach of a cell lies within as many rows of it: each tile is
        # transformed with that many rows of its neighbours around it.
        reach = FIELD_REACH / spec.resolution
        margin = int(np.ceil(reach)) + 1
        for top in range(0, spec.height, TILE_ROWS):
            bottom = min(spec.height, top + TILE_ROWS)
            lo, hi = max(0, top - margin), min(spec.height, bottom + margin)
            block = owner[lo:hi]
            if not (block >= 0).any():
                continue
            dist, (ir, ic) = ndimage.distance_transform_edt(block < 0, return_indices=True)
            keep = slice(top - lo, bottom - lo)
            d, near = dist[keep], block[ir[keep], ic[keep]]
            self.nearest[top:bottom] = np.where(d <= reach, near, -1)
            self.distance[top:bottom] = np.minimum(d * spec.resolution, FIELD_REACH)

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
