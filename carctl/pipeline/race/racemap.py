"""The race map: what one mapping lap yields and a later run (or restart) drives on.

Built off the per-scan path (seconds of work): the pose graph corrected, every node's scan
laid into an occupancy grid, the wall points with their nearest-wall field for
localisation, and the centred corridor for the raceline.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from carctl.messages import FloatArray
from carctl.pipeline.race import se2
from carctl.pipeline.race.centerline import corridor_from_loop
from carctl.pipeline.race.gridmap import Occupancy, WallField, wall_normals
from carctl.pipeline.race.mapper import MapSnapshot, span_edges
from carctl.pipeline.race.posegraph import optimise
from carctl.pipeline.race.raceline import Corridor


@dataclass(frozen=True)
class RaceMap:
    """Walls (occupancy and wall points), the corridor, and where the mapping began."""

    occupancy: Occupancy
    corridor: Corridor
    path: FloatArray  # the corrected mapping path (LiDAR positions), closed
    start: FloatArray  # LiDAR pose where mapping began (the frame's origin)
    meta: dict[str, object] = field(default_factory=dict)

    def wall_points(self) -> FloatArray:
        return self.occupancy.wall_points()

    def field(self) -> WallField:
        pts = self.wall_points()
        return WallField(self.occupancy.spec, pts, wall_normals(pts))


@dataclass(frozen=True)
class Built:
    """A map and how the frame it was tracked in maps onto it."""

    race_map: RaceMap
    correction: FloatArray  # corrected ⊕ tracked⁻¹ at the loop's last node
    loop_error: float  # m the loop was open before the correction


def build_map(snap: MapSnapshot) -> Built:
    """Correct the pose graph and turn the lap's scans into a race map."""
    poses = optimise(snap.poses, snap.edges + span_edges(snap.poses, snap.points))
    world = np.vstack([se2.transform(p, pts) for p, pts in zip(poses, snap.points, strict=True)])
    occ = Occupancy.from_points(world)
    loop = poses[:, :2]
    corridor = corridor_from_loop(loop, occ.walls(), occ.spec)
    last = len(poses) - 1
    correction = se2.compose(poses[last], se2.inverse(snap.poses[last]))
    loop_edge = [e for e in snap.edges if e.i == 0 and e.j == last]
    gap = 0.0
    if loop_edge:
        predicted = se2.compose(snap.poses[0], loop_edge[0].z)
        gap = float(np.hypot(*(predicted[:2] - snap.poses[last][:2])))
    meta: dict[str, object] = {"nodes": len(poses), "loop_error_m": round(gap, 3)}
    return Built(RaceMap(occ, corridor, loop, poses[0].copy(), meta), correction, gap)
