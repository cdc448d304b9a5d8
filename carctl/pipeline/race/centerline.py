"""Track bounds from the map: the driven loop → the centre line with the width to each side.

The car's own path round the mapping lap is a closed loop inside the track, so it gives
the track's order and topology without skeletonising the free space. From each point of
the loop the walls are found along its normal in the occupancy grid (the first wall cell
each way); the loop is then moved halfway toward the wider side, smoothed and measured
again, a few rounds, which centres it.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from carctl.messages import FloatArray
from carctl.pipeline import geometry as geo
from carctl.pipeline.race.gridmap import GridSpec
from carctl.pipeline.race.raceline import Corridor, normals

SPACING = 0.05
"""m between the centre line's points (as the simulator's tracks)."""

REACH = 5.0
"""m searched along each normal for a wall; a side open farther counts this wide."""


CHUNK = 512
"""Loop points probed at a time (the probes of all of them would be tens of MB)."""


def side_distances(
    loop: FloatArray, walls: npt.NDArray[np.bool_], spec: GridSpec, reach: float = REACH
) -> tuple[FloatArray, FloatArray]:
    """Distance along the left and the right normal to the first wall cell."""
    nrm = normals(loop)
    steps = np.arange(0.0, reach, spec.resolution / 2.0)
    out = []
    for side in (1.0, -1.0):
        first = np.empty(len(loop), dtype=np.int64)
        for a in range(0, len(loop), CHUNK):
            b = min(len(loop), a + CHUNK)
            probe = loop[a:b, None, :] + side * nrm[a:b, None, :] * steps[None, :, None]
            col, row, inside = spec.cells(probe.reshape(-1, 2))
            flat_hit = np.zeros(len(col), dtype=bool)
            flat_hit[inside] = walls[row[inside], col[inside]]
            hit = flat_hit.reshape(b - a, len(steps))
            first[a:b] = np.where(hit.any(axis=1), hit.argmax(axis=1), len(steps) - 1)
        out.append(steps[first])
    return out[0], out[1]


def corridor_from_loop(
    loop: FloatArray, walls: npt.NDArray[np.bool_], spec: GridSpec, rounds: int = 4
) -> Corridor:
    """The centred corridor around a closed loop driven inside the track."""
    center = geo.resample_loop(geo.smooth_loop(geo.resample_loop(loop, SPACING), 4.0), SPACING)
    for _ in range(rounds):
        wl, wr = side_distances(center, walls, spec)
        shifted = center + normals(center) * (0.5 * (wl - wr))[:, None]
        center = geo.resample_loop(geo.smooth_loop(shifted, 0.5 / SPACING), SPACING)
    wl, wr = side_distances(center, walls, spec)
    # The wall cells' centres lie up to half a cell inside the wall's face.
    half = 0.5 * spec.resolution
    return Corridor(center, np.maximum(wl - half, 0.0), np.maximum(wr - half, 0.0))
