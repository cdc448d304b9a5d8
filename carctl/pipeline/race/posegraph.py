"""Pose-graph correction: node poses that best agree with all measured relative poses.

Nodes are poses along the mapping lap; edges are relative poses measured by scan matching
between consecutive nodes and, once, between the last node and the first when the car is
back at its start (the loop closure). Each edge's residual is the SE(2) difference between
the measured and the predicted relative pose, weighted by its standard deviations; the
first node is held fixed and ``scipy.optimize.least_squares`` (with the Jacobian's sparsity
given, so a lap of a thousand nodes solves in a second or two) spreads the loop's error
over the lap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.optimize import least_squares

from carctl.messages import FloatArray


@dataclass(frozen=True)
class Edge:
    """Node ``j`` measured from node ``i``: ``z`` = (dx, dy, dθ) in i's frame."""

    i: int
    j: int
    z: FloatArray
    sigma_xy: float = 0.02
    sigma_theta: float = 0.005


def _wrap(a: FloatArray) -> FloatArray:
    out: FloatArray = (a + np.pi) % (2.0 * np.pi) - np.pi
    return out


def _residuals(
    x: FloatArray, fixed: FloatArray, ii: np.ndarray, jj: np.ndarray, z: FloatArray, w: FloatArray
) -> FloatArray:
    poses = np.vstack((fixed[None], x.reshape(-1, 3)))
    pi, pj = poses[ii], poses[jj]
    c, s = np.cos(pi[:, 2]), np.sin(pi[:, 2])
    dx, dy = pj[:, 0] - pi[:, 0], pj[:, 1] - pi[:, 1]
    ex = c * dx + s * dy - z[:, 0]
    ey = -s * dx + c * dy - z[:, 1]
    et = _wrap(pj[:, 2] - pi[:, 2] - z[:, 2])
    out: FloatArray = (np.column_stack((ex, ey, et)) * w).ravel()
    return out


def optimise(poses: FloatArray, edges: list[Edge]) -> FloatArray:
    """Corrected poses (n, 3); ``poses`` is the initial guess, node 0 stays where it is."""
    n = len(poses)
    if n < 2 or not edges:
        return poses.copy()
    ii = np.array([e.i for e in edges])
    jj = np.array([e.j for e in edges])
    z = np.array([e.z for e in edges], dtype=np.float64)
    w = np.array([[1 / e.sigma_xy, 1 / e.sigma_xy, 1 / e.sigma_theta] for e in edges])
    m = len(edges)
    # Each residual row depends on the unknowns of its two nodes (node 0 is not unknown).
    rows, cols = [], []
    for k, (a, b) in enumerate(zip(ii, jj, strict=True)):
        for node in (a, b):
            if node == 0:
                continue
            for r in range(3):
                for c in range(3):
                    rows.append(3 * k + r)
                    cols.append(3 * (node - 1) + c)
    pattern = sparse.coo_matrix(
        (np.ones(len(rows)), (rows, cols)), shape=(3 * m, 3 * (n - 1))
    ).tocsr()
    res = least_squares(
        _residuals,
        poses[1:].ravel(),
        jac_sparsity=pattern,
        method="trf",
        x_scale="jac",
        args=(poses[0], ii, jj, z, w),
        max_nfev=50,
    )
    out = np.vstack((poses[:1], res.x.reshape(-1, 3)))
    out[:, 2] = _wrap(out[:, 2])
    return out
