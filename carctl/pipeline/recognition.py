"""The recognition chain (docs/algorithms.md#recognition-chain): points → voxels → clusters → walls.

One call per scan. Every stage's output stays in the result, so the HUD's scan view can
draw the voxels with their scores, the cluster labels and the wall/obstacle roles, and a
probe can time each stage (``carctl bench`` reports them per chain).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carctl.params import LiveParams
from carctl.pipeline.clusters import Clusters, cluster
from carctl.pipeline.points import Points
from carctl.pipeline.timing import NULL_PROBE, Probe
from carctl.pipeline.voxels import BoolArray, Voxels, voxelise
from carctl.pipeline.walldetect import (
    ROLE_NOISE,
    ROLE_OUTSIDE,
    Obstacle,
    Wall,
    WallDetection,
    detect_walls,
)

STAGE_VOXELS = "voxels"
STAGE_CLUSTERS = "clusters"
STAGE_WALLS = "walls"


@dataclass(frozen=True, eq=False)
class Recognition:
    """All stage outputs of one scan; ``left``/``right``/``obstacles`` are what drivers use.

    Compared by identity (its arrays have no single truth value): WF5 passes it in its
    request's ``debug`` and the HUD thins it only when a client watches.
    """

    voxels: Voxels
    clusters: Clusters
    detection: WallDetection

    @property
    def left(self) -> Wall:
        return self.detection.left

    @property
    def right(self) -> Wall:
        return self.detection.right

    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        return self.detection.obstacles

    def hud(self) -> dict[str, object]:
        """Plain lists for the HUD's scan view: voxels, scores, labels, roles, obstacles."""
        v = self.voxels
        return {
            "voxel_size": v.size,
            "x": [round(float(a), 3) for a in v.x],
            "y": [round(float(a), 3) for a in v.y],
            "score": [round(float(a), 3) for a in v.scores],
            "cluster": [int(a) for a in self.clusters.labels],
            "role": [int(a) for a in self.detection.roles],
            "obstacles": [o.as_dict() for o in self.obstacles],
            "left_circle": self.left.circle.as_dict() if self.left.circle.valid else None,
            "right_circle": self.right.circle.as_dict() if self.right.circle.valid else None,
        }


def solid_voxels(rec: Recognition) -> BoolArray:
    """Voxels something stands in: every role but noise and what was seen through a gap
    beyond a wall."""
    roles = rec.detection.roles
    return np.asarray((roles != ROLE_NOISE) & (roles != ROLE_OUTSIDE), dtype=np.bool_)


def recognise(points: Points, params: LiveParams, probe: Probe | None = None) -> Recognition:
    """Run boxing, clustering and wall detection on the car-frame ``points`` of one scan."""
    pr = probe or NULL_PROBE
    voxels = voxelise(points.x, points.y, params.boxing)
    pr.mark(STAGE_VOXELS)
    cp = params.clustering
    clusters = cluster(voxels.xy(), cp.cluster_epsilon, cp.cluster_minimum_points)
    pr.mark(STAGE_CLUSTERS)
    detection = detect_walls(
        voxels.x,
        voxels.y,
        clusters.labels,
        params.wall_detection,
        voxel_size=voxels.size,
        eps=cp.cluster_epsilon,
        counts=voxels.counts,
        min_points=cp.cluster_minimum_points,
    )
    pr.mark(STAGE_WALLS)
    return Recognition(voxels, clusters, detection)
