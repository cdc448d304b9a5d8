"""Clustering (docs/algorithms.md#clustering): DBSCAN over the voxel centres, noise dropped.

scikit-learn's ``DBSCAN`` is the reference, but on the 100-300 voxels of one scan its
per-call overhead (parameter validation, estimator set-up, a Python-level neighbour loop)
costs ~0.9 ms at the median and several ms at p99 on the car's machine, a third of the
whole 2.5 ms budget. This module computes the same clustering in a few vectorised steps:

1. neighbour pairs within ``eps`` from a k-d tree (``cKDTree.query_pairs``, C code);
2. core points: at least ``min_samples`` points within ``eps``, the point itself counted;
3. connected components of the core-core graph by min-label propagation with pointer
   jumping (converges in a handful of rounds even along a long wall);
4. clusters numbered, and border points assigned, exactly as sklearn's BFS does: clusters
   in order of their lowest-index core point, a border point to the lowest-numbered
   cluster that has a core point within ``eps`` of it.

``tests/test_clusters.py`` checks label-for-label equality with sklearn on random inputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from carctl.messages import FloatArray
from carctl.pipeline.voxels import IntArray

NOISE = -1
"""Label of points that belong to no cluster (sklearn's convention)."""


@dataclass(frozen=True)
class Clusters:
    """One label per voxel (``NOISE`` or 0..n_clusters-1)."""

    labels: IntArray
    n_clusters: int

    def members(self, label: int) -> IntArray:
        return np.flatnonzero(self.labels == label).astype(np.int64)


def neighbour_pairs(xy: FloatArray, eps: float) -> IntArray:
    """All pairs (i < j) with distance <= ``eps``, as an (m, 2) array."""
    if xy.shape[0] < 2 or eps < 0.0:
        return np.empty((0, 2), dtype=np.int64)
    pairs = cKDTree(xy).query_pairs(eps, output_type="ndarray")
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


def _components(n: int, a: IntArray, b: IntArray) -> IntArray:
    """Smallest node index of each node's connected component over edges (a, b)."""
    root = np.arange(n, dtype=np.int64)
    ra, rb = a, b  # the edges' roots while every node is its own
    jumps = (n - 1).bit_length()
    # Same-shape integer arrays: ``(p == q).all()`` is ``np.array_equal`` without its
    # checks, which cost more than the comparison on a scan's hundred voxels. Done when
    # both ends of every edge share a root: as every root is its own root, the component's
    # smallest node (whose root cannot be smaller) is then the root of all its nodes.
    while not bool((ra == rb).all()):
        lo = np.minimum(ra, rb)
        np.minimum.at(root, a, lo)
        np.minimum.at(root, b, lo)
        # Point every node at its root's root: a chain has fewer than n links, so after
        # ``jumps`` steps every node points at the end of its chain, a root of its own.
        # Cheaper than testing for a fixed point after each step.
        for _ in range(jumps):
            root = root[root]
        ra, rb = root[a], root[b]
    return root


def dbscan(xy: FloatArray, eps: float, min_samples: int) -> IntArray:
    """DBSCAN labels identical to ``sklearn.cluster.DBSCAN(eps, min_samples).fit(xy)``.

    ``eps`` <= 0 finds no neighbours (sklearn refuses it), so only ``min_samples`` <= 1
    makes clusters then: every point its own.
    """
    n = int(xy.shape[0])
    labels = np.full(n, NOISE, dtype=np.int64)
    if n == 0:
        return labels
    pairs = neighbour_pairs(xy, eps) if eps > 0.0 else np.empty((0, 2), dtype=np.int64)
    a, b = pairs[:, 0], pairs[:, 1]
    # Neighbours within eps, the point itself not counted (hence the - 1).
    core = np.bincount(pairs.ravel(), minlength=n) >= min_samples - 1
    if not bool(core.any()):
        return labels
    core_a, core_b = core[a], core[b]
    both = core_a & core_b
    root = _components(n, a[both], b[both])
    core_idx = core.nonzero()[0]
    core_root = root[core_idx]
    # Roots are the smallest index of each component, so numbering roots by value numbers
    # the clusters in order of their lowest-index core point, as sklearn's scan does. A
    # running count over a table of node indices numbers them as np.unique's inverse
    # would, at a fraction of its cost.
    is_root = np.zeros(n, dtype=np.bool_)
    is_root[core_root] = True
    number = is_root.cumsum() - 1
    n_roots = int(number[-1]) + 1
    labels[core_idx] = number[core_root]
    one = core_a != core_b
    if bool(one.any()):
        a1, b1, a_is_core = a[one], b[one], core_a[one]
        ca = np.where(a_is_core, a1, b1)
        border = np.where(a_is_core, b1, a1)
        best = np.full(n, n_roots, dtype=np.int64)
        np.minimum.at(best, border, labels[ca])
        hit = (best < n_roots).nonzero()[0]
        labels[hit] = best[hit]
    return labels


def cluster(xy: FloatArray, eps: float, min_points: int) -> Clusters:
    """Cluster voxel centres; noise keeps the label ``NOISE`` and joins no cluster."""
    labels = dbscan(xy, eps, min_points)
    n_clusters = int(labels.max()) + 1 if labels.shape[0] else 0
    return Clusters(labels, max(n_clusters, 0))
