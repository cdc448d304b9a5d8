"""Point-to-line scan matching: a scan's points against reference points with normals.

Each point of the scan, placed by the pose guess, is paired with its nearest reference
point; its residual is the distance along that point's normal (the wall through it), so a
point may slide along the wall without cost, as it does on a real surface. Gauss-Newton on
the three pose unknowns converges in a few steps from a good prior (Censi's PLICP works
the same way). The pairing is pluggable: a k-d tree over a few recent scans while mapping,
a lookup in a precomputed nearest-wall field when localising in the map
(:mod:`carctl.pipeline.race.gridmap`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from carctl.messages import FloatArray, Scan
from carctl.pipeline.race import se2

BoolArray = npt.NDArray[np.bool_]

INLIER = 0.1
"""m: a point whose residual is within this counts as on a known wall."""

HUBER = 0.05
"""m: residuals beyond this weigh less (Huber), so a box beside a wall pulls little."""

LEVER = 1.0
"""m: heading is scaled by this lever when the confidence compares it with position."""


@dataclass(frozen=True)
class Correspondence:
    """For each scan point: its reference point, that point's normal, and the distance."""

    q: FloatArray  # (n, 2)
    normal: FloatArray  # (n, 2)
    distance: FloatArray  # (n,) point-to-point
    valid: BoolArray  # (n,)


class Reference(Protocol):
    """What scan points are matched against."""

    def correspond(self, points: FloatArray, gate: float) -> Correspondence: ...


@dataclass(frozen=True)
class Match:
    """A matched pose with the evidence behind it."""

    pose: FloatArray
    inliers: float  # share of the scan's points on a known wall
    rms: float  # m, over the inliers
    min_eigen: float  # smallest eigenvalue of the normalised information (1/m²)
    n_points: int
    info: FloatArray = field(default_factory=lambda: np.zeros((3, 3)))
    """Σ JᵀJ over the inliers (x, y, θ; θ about the pose's position): what the scan pins
    and what it leaves free, e.g. the way along a corridor."""

    def trusted(self, min_inliers: float, max_rms: float, min_eigen: float) -> bool:
        return self.inliers >= min_inliers and self.rms <= max_rms and self.min_eigen >= min_eigen


def scan_points(scan: Scan, stride: int, max_range: float, min_range: float = 0.1) -> FloatArray:
    """Every ``stride``-th valid return in the sensor frame (x forward, y left)."""
    r = scan.ranges[::stride]
    a = scan.angles[::stride]
    ok = np.isfinite(r) & (r >= max(min_range, scan.range_min)) & (r <= max_range)
    out: FloatArray = np.column_stack((r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])))
    return out


def scan_normals(points: FloatArray, max_gap: float = 0.25) -> tuple[FloatArray, BoolArray]:
    """Normals of points ordered along the scan, from their neighbours; points at an edge
    (a neighbour farther than ``max_gap``) get none."""
    n = len(points)
    if n < 3:
        return np.zeros((n, 2)), np.zeros(n, dtype=bool)
    prev = np.vstack((points[:1], points[:-1]))
    nxt = np.vstack((points[1:], points[-1:]))
    tangent = nxt - prev
    gap_prev = np.linalg.norm(points - prev, axis=1)
    gap_next = np.linalg.norm(nxt - points, axis=1)
    ok = (gap_prev < max_gap) & (gap_next < max_gap)
    ok[0] = ok[-1] = False
    norm = np.linalg.norm(tangent, axis=1)
    ok &= norm > 1e-6
    norm = np.where(norm > 1e-6, norm, 1.0)
    normals: FloatArray = np.column_stack((-tangent[:, 1], tangent[:, 0])) / norm[:, None]
    return normals, ok


class CloudReference:
    """Reference points with normals in one frame, paired through a k-d tree."""

    def __init__(self, points: FloatArray, normals: FloatArray) -> None:
        self.points = points
        self.normals = normals
        self.tree = cKDTree(points) if len(points) else None

    def correspond(self, points: FloatArray, gate: float) -> Correspondence:
        n = len(points)
        if self.tree is None or n == 0:
            z = np.zeros((n, 2))
            return Correspondence(z, z, np.full(n, np.inf), np.zeros(n, dtype=bool))
        d, idx = self.tree.query(points, distance_upper_bound=gate)
        valid = np.isfinite(d)
        idx = np.where(valid, idx, 0)
        return Correspondence(self.points[idx], self.normals[idx], d, valid)


def _weights(residual: FloatArray) -> FloatArray:
    a = np.abs(residual)
    out: FloatArray = np.where(a <= HUBER, 1.0, HUBER / np.maximum(a, 1e-12))
    return out


def _system(
    world: FloatArray, centre: FloatArray, c: Correspondence
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Residuals, Jacobian rows (x, y, θ) and weights of the valid pairs."""
    v = c.valid
    p, q, nrm = world[v], c.q[v], c.normal[v]
    r = np.einsum("ij,ij->i", nrm, p - q)
    arm = p - centre
    jac = np.column_stack((nrm[:, 0], nrm[:, 1], nrm[:, 1] * arm[:, 0] - nrm[:, 0] * arm[:, 1]))
    return r, jac, _weights(r)


def align(
    source: FloatArray,
    ref: Reference,
    prior: FloatArray,
    *,
    gates: tuple[float, ...] = (0.5, 0.3, 0.2, 0.15, 0.1, 0.1, 0.1, 0.1),
    prior_weight: float = 0.0,
    heading_weight: float | None = None,
) -> Match:
    """The pose that lays ``source`` (points in the sensor frame) on ``ref``, from ``prior``.

    ``prior_weight`` (per unit of the summed point weights) ties the position to the prior
    along directions the scan does not constrain, e.g. along a featureless corridor or
    round a constant-radius curve (turning about its centre changes nothing the LiDAR
    sees); ``heading_weight`` (default: the same) does so for the heading, which the
    odometry knows less well than the distance driven.
    """
    w_theta = prior_weight if heading_weight is None else heading_weight
    x = prior.astype(np.float64).copy()
    n = len(source)
    if n < 10:
        return Match(x, 0.0, math.inf, 0.0, n)
    for gate in gates:
        world = se2.transform(x, source)
        c = ref.correspond(world, gate)
        if int(c.valid.sum()) < 10:
            return Match(x, 0.0, math.inf, 0.0, n)
        r, jac, w = _system(world, x[:2], c)
        h = jac.T @ (jac * w[:, None])
        g = jac.T @ (w * r)
        if prior_weight > 0.0 or w_theta > 0.0:
            lam = float(w.sum()) * np.array([prior_weight, prior_weight, w_theta * LEVER**2])
            dp = x - prior
            dp[2] = se2.wrap(float(dp[2]))
            h = h + np.diag(lam)
            g = g + lam * dp
        try:
            step = -np.linalg.solve(h + 1e-9 * np.eye(3), g)
        except np.linalg.LinAlgError:
            break
        # Applied about the pose's position: the Jacobian's rotation is about ``x[:2]``.
        x[:2] += step[:2]
        x[2] = se2.wrap(float(x[2] + step[2]))
        if abs(step[0]) + abs(step[1]) < 1e-4 and abs(step[2]) < 1e-4 and gate <= gates[-1]:
            break
    return evaluate(source, ref, x)


def evaluate(source: FloatArray, ref: Reference, x: FloatArray) -> Match:
    """The evidence for pose ``x``: inliers, their residual and how well they pin the pose."""
    n = len(source)
    world = se2.transform(x, source)
    c = ref.correspond(world, 2.0 * INLIER)
    r, jac, _ = _system(world, x[:2], c)
    ok = np.abs(r) <= INLIER
    k = int(ok.sum())
    if k < 3:
        return Match(x, k / max(n, 1), math.inf, 0.0, n)
    total = jac[ok].T @ jac[ok]
    scale = np.array([1.0, 1.0, 1.0 / LEVER])
    eig = float(np.linalg.eigvalsh(total * np.outer(scale, scale) / k)[0])
    rms = float(np.sqrt(np.mean(r[ok] ** 2)))
    return Match(x, k / n, rms, eig, n, total)
