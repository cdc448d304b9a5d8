from __future__ import annotations

import numpy as np
import pytest

from carctl.params import BoxingParams
from carctl.pipeline.voxels import (
    MIN_VOXEL_SIZE,
    in_voxels,
    statistical_outliers,
    subsample,
    voxelise,
)
from tests.recognition_scenes import segment

ALL = BoxingParams(lidar_point_percentage=1.0)


def test_counts_centres_and_scores() -> None:
    x = np.array([0.01, 0.02, 0.14, 0.16, -0.01])
    y = np.array([0.01, 0.05, 0.10, 0.01, 0.01])
    v = voxelise(x, y, ALL)
    cells = {(round(a, 3), round(b, 3)): int(c) for a, b, c in zip(v.x, v.y, v.counts, strict=True)}
    assert cells == {(0.075, 0.075): 3, (0.225, 0.075): 1, (-0.075, 0.075): 1}
    assert int(v.counts.sum()) == 5
    assert float(v.scores.max()) == 1.0
    assert np.allclose(v.scores, v.counts / 3.0)


def test_result_does_not_depend_on_point_order() -> None:
    rng = np.random.default_rng(3)
    xy = rng.uniform(-5.0, 5.0, (400, 2))
    a = voxelise(xy[:, 0], xy[:, 1], ALL)
    perm = rng.permutation(400)
    b = voxelise(xy[perm, 0], xy[perm, 1], ALL)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.y, b.y)
    assert np.array_equal(a.counts, b.counts)


def test_subsample_is_even_and_exact() -> None:
    assert subsample(10, 0.5).tolist() == [0, 2, 4, 6, 8]
    assert subsample(10, 1.0).tolist() == list(range(10))
    assert subsample(10, 0.0).shape[0] == 0
    assert subsample(3, 0.01).tolist() == [0]  # a tiny share still keeps one point
    assert subsample(1081, 0.5).shape[0] == 540


def test_point_percentage_reduces_counts() -> None:
    wall = segment(0.0, 1.0, 6.0, 1.0)
    full = voxelise(wall[:, 0], wall[:, 1], ALL)
    half = voxelise(wall[:, 0], wall[:, 1], BoxingParams(lidar_point_percentage=0.5))
    assert int(half.counts.sum()) == round(wall.shape[0] * 0.5)
    assert int(full.counts.sum()) == wall.shape[0]
    assert voxelise(wall[:, 0], wall[:, 1], BoxingParams(lidar_point_percentage=0.0)).n == 0


def test_score_filter_drops_sparse_voxels_only_when_enabled() -> None:
    x = np.concatenate((np.full(100, 0.05), [3.0]))
    y = np.concatenate((np.full(100, 0.05), [3.0]))
    on = voxelise(x, y, BoxingParams(lidar_point_percentage=1.0, filter_by_min_score=0.05))
    assert on.n == 1 and int(on.counts[0]) == 100
    off = voxelise(
        x,
        y,
        BoxingParams(
            lidar_point_percentage=1.0, filter_by_min_score=0.05, filter_by_min_score_enabled=False
        ),
    )
    assert off.n == 2
    # The seed default 0.002 keeps a single point next to a 100-point voxel (score 0.01).
    assert voxelise(x, y, ALL).n == 2


def test_sor_removes_isolated_points() -> None:
    wall = segment(0.0, 1.0, 6.0, 1.0)
    strays = np.array([[2.0, -2.0], [4.0, 3.5], [-1.5, -1.5]])
    xy = np.vstack((wall, strays))
    mask = statistical_outliers(xy[:, 0], xy[:, 1], k=8, std_ratio=1.0)
    assert mask[-3:].all()
    assert not mask[: wall.shape[0]].any()
    plain = voxelise(xy[:, 0], xy[:, 1], ALL)
    cleaned = voxelise(
        xy[:, 0], xy[:, 1], BoxingParams(lidar_point_percentage=1.0, sor_enabled=True)
    )
    assert plain.n - cleaned.n == 3
    assert np.allclose(cleaned.y, 0.975)  # only the wall row of voxels is left


@pytest.mark.parametrize("n", [0, 1])
def test_degenerate_inputs(n: int) -> None:
    x = np.zeros(n)
    v = voxelise(x, x, BoxingParams(lidar_point_percentage=1.0, sor_enabled=True))
    assert v.n == n


def test_invalid_points_and_zero_size() -> None:
    x = np.array([0.0, np.nan, np.inf, 1.0])
    y = np.array([0.0, 0.0, 0.0, 1.0])
    v = voxelise(x, y, BoxingParams(lidar_point_percentage=1.0, voxel_size=0.0))
    assert v.n == 2
    assert v.size == MIN_VOXEL_SIZE


def test_in_voxels_maps_each_point_to_the_voxel_it_was_counted_in() -> None:
    rng = np.random.default_rng(7)
    xy = rng.uniform(-3.0, 3.0, (300, 2))
    v = voxelise(xy[:, 0], xy[:, 1], ALL)
    everything = in_voxels(v, np.ones(v.n, dtype=np.bool_), xy[:, 0], xy[:, 1])
    assert bool(everything.all())  # negative cells and cell borders included
    # Only the voxels asked for: the points within half an edge of their centres.
    keep = v.counts >= 2
    inside = in_voxels(v, keep, xy[:, 0], xy[:, 1])
    half = v.size / 2.0
    near = (np.abs(xy[:, None, 0] - v.x[keep][None, :]) < half) & (
        np.abs(xy[:, None, 1] - v.y[keep][None, :]) < half
    )
    assert inside.tolist() == near.any(axis=1).tolist()
    assert int(inside.sum()) == int(v.counts[keep].sum())
    assert not bool(in_voxels(v, np.zeros(v.n, dtype=np.bool_), xy[:, 0], xy[:, 1]).any())
    assert in_voxels(v, keep, np.zeros(0), np.zeros(0)).shape == (0,)
