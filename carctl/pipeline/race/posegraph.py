"""Pose-graph correction: node poses that best agree with all measured relative poses.

Nodes are poses along the mapping lap; edges are relative poses measured by scan matching
between consecutive nodes and, once, between the last node and the first when the car is
back at its start (the loop closure). Each edge's residual is the SE(2) difference between
the measured and the predicted relative pose, weighted by its standard deviations; the
first node is held fixed. Gauss-Newton on the sparse normal equations (the Jacobian is
analytic and has two 3 × 3 blocks per edge; ``scipy.sparse.linalg.spsolve``) spreads the
loop's error over the lap in a few steps: 0.2 s for Budapest's 1,153 nodes, where
``scipy.optimize.least_squares`` with the Jacobian's sparsity (finite differences, LSMR
steps) took 7–22 s to a slightly higher cost (tests/test_race.py compares the two).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import sparse
from scipy.sparse.linalg import spsolve

from carctl.messages import FloatArray

MAX_STEPS = 20
STEP_TOL = 1e-9
"""Gauss-Newton steps at most, and the largest change (m or rad) that ends them early."""


@dataclass(frozen=True)
class Edge:
    """Node ``j`` measured from node ``i``: ``z`` = (dx, dy, dθ) in i's frame.

    Its weight is ``sigma_xy`` / ``sigma_theta``, or, when given, ``info``: the 3 × 3
    information matrix of (dx, dy, dθ) in i's frame, for a match that pins some directions
    and not others (along a corridor it knows the lateral offset and the heading, not how
    far along the car is).
    """

    i: int
    j: int
    z: FloatArray
    sigma_xy: float = 0.02
    sigma_theta: float = 0.005
    info: FloatArray | None = None

    def sqrt_info(self) -> FloatArray:
        """L with Lᵀ L the information: L r is the residual whose squares are summed."""
        if self.info is None:
            return np.diag([1 / self.sigma_xy, 1 / self.sigma_xy, 1 / self.sigma_theta])
        out: FloatArray = np.asarray(np.linalg.cholesky(self.info).T, dtype=np.float64)
        return out


def corridor_info(
    along: FloatArray, sigma_along: float, sigma_across: float, sigma_theta: float
) -> FloatArray:
    """Information of a relative pose known to ``sigma_across`` across the unit direction
    ``along`` (in the edge's frame), only to ``sigma_along`` along it."""
    u = np.asarray(along, dtype=np.float64) / float(np.hypot(*along))
    n = np.array([-u[1], u[0]])
    info = np.zeros((3, 3))
    info[:2, :2] = np.outer(u, u) / sigma_along**2 + np.outer(n, n) / sigma_across**2
    info[2, 2] = 1.0 / sigma_theta**2
    return info


def _wrap(a: FloatArray) -> FloatArray:
    out: FloatArray = (a + np.pi) % (2.0 * np.pi) - np.pi
    return out


@dataclass(frozen=True)
class _Graph:
    ii: npt.NDArray[np.int64]
    jj: npt.NDArray[np.int64]
    z: FloatArray  # (m, 3)
    w: FloatArray  # (m, 3, 3): each edge's square root of its information

    @classmethod
    def of(cls, edges: list[Edge]) -> _Graph:
        return cls(
            np.array([e.i for e in edges], dtype=np.int64),
            np.array([e.j for e in edges], dtype=np.int64),
            np.array([e.z for e in edges], dtype=np.float64),
            np.array([e.sqrt_info() for e in edges], dtype=np.float64),
        )

    def residuals(self, poses: FloatArray) -> FloatArray:
        """(m, 3) weighted residuals: the measured relative pose less the predicted one."""
        pi, pj = poses[self.ii], poses[self.jj]
        c, s = np.cos(pi[:, 2]), np.sin(pi[:, 2])
        dx, dy = pj[:, 0] - pi[:, 0], pj[:, 1] - pi[:, 1]
        ex = c * dx + s * dy - self.z[:, 0]
        ey = -s * dx + c * dy - self.z[:, 1]
        et = _wrap(pj[:, 2] - pi[:, 2] - self.z[:, 2])
        out: FloatArray = np.einsum("mab,mb->ma", self.w, np.column_stack((ex, ey, et)))
        return out

    def jacobian(self, poses: FloatArray) -> sparse.csr_matrix:
        """d residuals / d poses of nodes 1..n-1 (node 0 is held), sparse."""
        n, m = len(poses), len(self.ii)
        pi, pj = poses[self.ii], poses[self.jj]
        c, s = np.cos(pi[:, 2]), np.sin(pi[:, 2])
        dx, dy = pj[:, 0] - pi[:, 0], pj[:, 1] - pi[:, 1]
        zero, one = np.zeros(m), np.ones(m)
        # Rows (ex, ey, eθ) by columns (x, y, θ) of node i, then of node j.
        block_i = np.stack(
            (-c, -s, -s * dx + c * dy, s, -c, -c * dx - s * dy, zero, zero, -one), axis=1
        )
        block_j = np.stack((c, s, zero, -s, c, zero, zero, zero, one), axis=1)
        # Each block weighted by the edge's square-root information (a 3 × 3 product).
        wi = np.einsum("mab,mbc->mac", self.w, block_i.reshape(m, 3, 3)).reshape(m, 9)
        wj = np.einsum("mab,mbc->mac", self.w, block_j.reshape(m, 3, 3)).reshape(m, 9)
        rows = np.repeat(3 * np.arange(m)[:, None] + np.arange(3)[None, :], 3, axis=1)
        cols = np.arange(3)[None, :].repeat(3, axis=0).ravel()[None, :]
        data = np.concatenate((wi, wj), axis=1).ravel()
        r = np.concatenate((rows, rows), axis=1).ravel()
        col = np.concatenate((3 * self.ii[:, None] + cols, 3 * self.jj[:, None] + cols), axis=1)
        full = sparse.csr_matrix((data, (r, col.ravel())), shape=(3 * m, 3 * n))
        out: sparse.csr_matrix = full[:, 3:]
        return out


def optimise(poses: FloatArray, edges: list[Edge]) -> FloatArray:
    """Corrected poses (n, 3); ``poses`` is the initial guess, node 0 stays where it is."""
    n = len(poses)
    if n < 2 or not edges:
        return poses.copy()
    graph = _Graph.of(edges)
    x = poses.astype(np.float64).copy()
    for _ in range(MAX_STEPS):
        jac = graph.jacobian(x)
        r = graph.residuals(x).ravel()
        normal = (jac.T @ jac).tocsc()
        step = np.asarray(spsolve(normal, -(jac.T @ r)), dtype=np.float64)
        if not np.all(np.isfinite(step)):
            break  # a graph that does not pin every node: keep the last poses
        x[1:] += step.reshape(-1, 3)
        x[:, 2] = _wrap(x[:, 2])
        if float(np.abs(step).max()) < STEP_TOL:
            break
    return x


def cost(poses: FloatArray, edges: list[Edge]) -> float:
    """The weighted sum of squared residuals the correction minimises."""
    return float(np.sum(_Graph.of(edges).residuals(poses) ** 2))
