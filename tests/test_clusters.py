from __future__ import annotations

import numpy as np
import pytest
from sklearn.cluster import DBSCAN

from carctl.params import BoxingParams
from carctl.pipeline.clusters import NOISE, cluster, dbscan
from carctl.pipeline.voxels import voxelise
from tests.recognition_scenes import segment


def _sklearn(xy: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    if xy.shape[0] == 0:
        return np.empty(0, dtype=np.int64)
    return np.asarray(DBSCAN(eps=eps, min_samples=min_samples).fit(xy).labels_)


@pytest.mark.parametrize("seed", range(40))
def test_same_labels_as_sklearn_on_random_points(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(0, 300))
    xy = rng.uniform(0.0, float(rng.uniform(1.0, 20.0)), (n, 2))
    eps = float(rng.uniform(0.05, 3.0))
    min_samples = int(rng.integers(1, 10))
    assert np.array_equal(dbscan(xy, eps, min_samples), _sklearn(xy, eps, min_samples))


@pytest.mark.parametrize("seed", range(10))
def test_same_labels_as_sklearn_on_voxel_centres(seed: int) -> None:
    # Voxel centres lie on a grid: many equal distances, the case where order matters.
    rng = np.random.default_rng(100 + seed)
    pts = np.vstack(
        [segment(*rng.uniform(-6.0, 6.0, 4)) for _ in range(6)] + [rng.uniform(-6, 6, (40, 2))]
    )
    v = voxelise(pts[:, 0], pts[:, 1], BoxingParams(lidar_point_percentage=1.0))
    for eps, ms in ((0.5, 3), (0.2, 2), (0.35, 4), (1.0, 6)):
        assert np.array_equal(dbscan(v.xy(), eps, ms), _sklearn(v.xy(), eps, ms))


def test_two_walls_and_noise() -> None:
    left = segment(0.0, 1.0, 5.0, 1.0, step=0.15)
    right = segment(0.0, -1.0, 5.0, -1.0, step=0.15)
    stray = np.array([[2.5, 0.0], [10.0, 10.0]])
    c = cluster(np.vstack((left, right, stray)), 0.5, 3)
    assert c.n_clusters == 2
    assert set(c.labels[: len(left)].tolist()) == {0}
    assert set(c.labels[len(left) : len(left) + len(right)].tolist()) == {1}
    assert c.labels[-2:].tolist() == [NOISE, NOISE]
    assert c.members(1).shape[0] == len(right)


def test_noise_only() -> None:
    rng = np.random.default_rng(7)
    xy = rng.uniform(-10.0, 10.0, (15, 2))
    c = cluster(xy, 0.5, 3)
    assert c.n_clusters == 0
    assert (c.labels == NOISE).all()


def test_eps_tiny_and_zero() -> None:
    xy = segment(0.0, 0.0, 3.0, 0.0, step=0.15)
    assert cluster(xy, 1e-6, 3).n_clusters == 0
    assert cluster(xy, 0.0, 3).n_clusters == 0
    # With one point enough for a core, every point is its own cluster.
    single = cluster(xy, 0.0, 1)
    assert single.n_clusters == xy.shape[0]
    assert single.labels.tolist() == list(range(xy.shape[0]))


def test_eps_huge_makes_one_cluster() -> None:
    rng = np.random.default_rng(2)
    xy = rng.uniform(-10.0, 10.0, (200, 2))
    c = cluster(xy, 10.0 * 30.0, 50)
    assert c.n_clusters == 1 and (c.labels == 0).all()


def test_empty_input() -> None:
    c = cluster(np.empty((0, 2)), 0.5, 3)
    assert c.n_clusters == 0 and c.labels.shape == (0,)


def test_border_point_goes_to_the_first_cluster_like_sklearn() -> None:
    # Point 4 is a border point within eps of a core of both clusters; the cluster whose
    # lowest-index core comes first (the one at 1.2..1.5) takes it.
    xs = [1.2, 1.3, 1.4, 1.5, 0.75, 0.0, 0.1, 0.2, 0.3]
    xy = np.column_stack((xs, np.zeros(len(xs))))
    ours = dbscan(xy, 0.5, 4)
    assert ours.tolist() == [0, 0, 0, 0, 0, 1, 1, 1, 1]
    assert np.array_equal(ours, _sklearn(xy, 0.5, 4))
