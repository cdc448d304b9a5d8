"""Minimum-curvature raceline inside a corridor, and its friction-limited speed profile.

The line is the reference centre line moved sideways along its normals, p_i = r_i + α_i n_i.
The curvature at each point, κ_i = (x'_i y''_i − y'_i x''_i) / |p'_i|³, with first and
second differences that are linear in α, is linearised about the reference (α = 0), so
Σ κ_i² becomes a quadratic in α: a bounded linear least-squares problem (the bounds are the
corridor less half the car and the safety margin) solved by ``scipy.optimize.lsq_linear``.
Solving again around the new line, evenly resampled, two or three times settles it. (Holding
|p'| fixed instead, as a simpler linearisation does, makes a line moved outward in a bend
look more curved, not less, and pulls it to the inside.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.optimize import lsq_linear

from carctl.messages import FloatArray
from carctl.pipeline import geometry as geo
from carctl.pipeline.speed_profile import CarLimits, friction_profile, lap_time

QP_SPACING = (1.0, 0.5)
"""m between the optimised points: the first round on a 1 m grid finds the line's shape in a
fraction of a second, the later ones refine it on 0.5 m (800 unknowns at 400 m, a dense
problem scipy solves in seconds); the finished line is smoothed and resampled finer."""

PROFILE_SPACING = 0.05
"""m between the points of the finished line and its speed profile."""

PATH_SMOOTHING = 0.3
"""m (Gaussian σ) the line is smoothed by before its curvature is taken, as ``track info``
smooths the centre line: rounds the kinks of a polygon without cutting corners."""

KAPPA_SMOOTHING = 0.25
"""m (Gaussian σ) the curvature is averaged over: second differences on a 5 cm grid are noisy."""


@dataclass(frozen=True)
class Corridor:
    """A closed centre line (evenly spaced, driving order) with the free width to each side."""

    center: FloatArray  # (n, 2)
    width_left: FloatArray  # (n,) m to the left wall
    width_right: FloatArray  # (n,) m to the right wall

    def __post_init__(self) -> None:
        n = len(self.center)
        if n < 8 or self.width_left.shape != (n,) or self.width_right.shape != (n,):
            raise ValueError("a corridor needs at least 8 points and one width per point")

    @property
    def length(self) -> float:
        return geo.loop_length(self.center)


@dataclass(frozen=True)
class Raceline:
    """The line to drive: evenly spaced closed path, its curvature and planned speeds."""

    path: FloatArray  # (m, 2)
    kappa: FloatArray
    v: FloatArray  # m/s at race_speed_scale 1
    ds: float
    mu: float

    @property
    def lap_time(self) -> float:
        return lap_time(self.v, self.ds)

    @property
    def length(self) -> float:
        return self.ds * len(self.path)


def normals(loop: FloatArray) -> FloatArray:
    """Unit normals to the left of the driving direction."""
    t = geo.tangents(loop)
    out: FloatArray = np.column_stack((-t[:, 1], t[:, 0]))
    return out


def _second_difference(n: int) -> sparse.csr_matrix:
    """The cyclic second-difference operator on n points."""
    i = np.arange(n)
    rows = np.concatenate((i, i, i))
    cols = np.concatenate(((i - 1) % n, i, (i + 1) % n))
    vals = np.concatenate((np.ones(n), -2.0 * np.ones(n), np.ones(n)))
    return sparse.csr_matrix((vals, (rows, cols)), shape=(n, n))


def _first_difference(n: int) -> sparse.csr_matrix:
    """The cyclic central first-difference operator on n points."""
    i = np.arange(n)
    rows = np.concatenate((i, i))
    cols = np.concatenate(((i - 1) % n, (i + 1) % n))
    vals = np.concatenate((-0.5 * np.ones(n), 0.5 * np.ones(n)))
    return sparse.csr_matrix((vals, (rows, cols)), shape=(n, n))


def _solve_offsets(ref: FloatArray, nrm: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """One linearised step: the offsets minimising Σ κ², κ linearised about the reference."""
    n = len(ref)
    d1, d2 = _first_difference(n), _second_difference(n)
    p1 = np.column_stack((d1 @ ref[:, 0], d1 @ ref[:, 1]))
    p2 = np.column_stack((d2 @ ref[:, 0], d2 @ ref[:, 1]))
    cross = p1[:, 0] * p2[:, 1] - p1[:, 1] * p2[:, 0]
    sq = np.maximum(np.einsum("ij,ij->i", p1, p1), 1e-12)
    kappa0 = cross / sq**1.5
    nx, ny = sparse.diags(nrm[:, 0]), sparse.diags(nrm[:, 1])
    dp1x, dp1y, dp2x, dp2y = d1 @ nx, d1 @ ny, d2 @ nx, d2 @ ny
    # κ = c / s^1.5 with c = x'y'' − y'x'' and s = x'² + y'²; all of x', y', x'', y''
    # are linear in α, so the derivative of κ follows by the product and chain rules.
    a = 1.0 / sq**1.5
    b = -3.0 * cross / sq**2.5  # ∂κ/∂s · 2
    jac = (
        sparse.diags(a * p2[:, 1]) @ dp1x
        + sparse.diags(a * p1[:, 0]) @ dp2y
        - sparse.diags(a * p2[:, 0]) @ dp1y
        - sparse.diags(a * p1[:, 1]) @ dp2x
        + sparse.diags(b * p1[:, 0]) @ dp1x
        + sparse.diags(b * p1[:, 1]) @ dp1y
    )
    res = lsq_linear(jac.toarray(), -kappa0, bounds=(lo, hi), method="trf", lsq_solver="exact")
    out: FloatArray = np.clip(res.x, lo, hi)
    return out


def min_curvature_line(corridor: Corridor, keep_out: float, iterations: int = 3) -> FloatArray:
    """The closed minimum-curvature line that stays ``keep_out`` m from both walls.

    Each round takes the line so far, evenly resampled, as the reference, so the held first
    differences stay those of an evenly spaced line. Where the corridor is narrower than
    twice ``keep_out`` the line keeps to its middle.
    """
    centre_normals = normals(corridor.center)
    line = geo.smooth_loop(corridor.center, 0.1 / _spacing(corridor))
    for k in range(max(1, iterations)):
        ref = geo.resample_loop(line, QP_SPACING[min(k, len(QP_SPACING) - 1)])
        near = _nearest_index(corridor.center, ref)
        # Where the reference lies across the corridor sets how far it may move each way.
        shift = np.einsum("ij,ij->i", ref - corridor.center[near], centre_normals[near])
        hi = corridor.width_left[near] - shift - keep_out
        lo = -(corridor.width_right[near] + shift - keep_out)
        mid = 0.5 * (lo + hi)
        tight = lo > hi
        lo, hi = np.where(tight, mid, lo), np.where(tight, mid, hi)
        nrm = normals(ref)
        alpha = _solve_offsets(ref, nrm, lo, hi)
        line = ref + alpha[:, None] * nrm
    return line


def _spacing(corridor: Corridor) -> float:
    return corridor.length / len(corridor.center)


def _nearest_index(points: FloatArray, query: FloatArray) -> np.ndarray:
    from scipy.spatial import cKDTree

    _, idx = cKDTree(points).query(query)
    return np.asarray(idx, dtype=np.int64)


def path_curvature(path: FloatArray) -> tuple[FloatArray, FloatArray, float]:
    """The path smoothed and evenly resampled, its curvature (averaged) and spacing."""
    dense = geo.resample_loop(path, PROFILE_SPACING)
    ds0 = geo.loop_length(dense) / len(dense)
    smooth = geo.smooth_loop(dense, PATH_SMOOTHING / ds0)
    ds = geo.loop_length(smooth) / len(smooth)
    kappa = geo.curvature(smooth)
    kappa = geo.smooth_loop(np.column_stack((kappa, kappa)), KAPPA_SMOOTHING / ds)[:, 0]
    return smooth, kappa, ds


def plan_speeds(path: FloatArray, mu: float, limits: CarLimits) -> Raceline:
    """The friction-circle speed profile along ``path`` (any closed line)."""
    smooth, kappa, ds = path_curvature(path)
    v = friction_profile(kappa, ds, mu, limits)
    return Raceline(smooth, kappa, v, ds, mu)


def plan_raceline(
    corridor: Corridor, keep_out: float, mu: float, limits: CarLimits, iterations: int = 3
) -> Raceline:
    """Corridor → minimum-curvature line ``keep_out`` m from the walls → speed profile."""
    return plan_speeds(min_curvature_line(corridor, keep_out, iterations), mu, limits)
