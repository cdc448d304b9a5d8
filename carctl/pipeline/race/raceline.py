"""Minimum-curvature raceline inside a corridor, and its friction-limited speed profile.

The line is the reference centre line moved sideways along its normals, p_i = r_i + α_i n_i.
The curvature at each point, κ_i = (x'_i y''_i − y'_i x''_i) / |p'_i|³, with first and
second differences that are linear in α, is linearised about the reference (α = 0), so
Σ κ_i² becomes a quadratic in α: a bounded linear least-squares problem (the bounds are the
corridor less half the car and the safety margin), solved by projected Newton on the sparse
normal equations.
Solving again around the new line, evenly resampled, two or three times settles it. (Holding
|p'| fixed instead, as a simpler linearisation does, makes a line moved outward in a bend
look more curved, not less, and pulls it to the inside.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import splu

from carctl.messages import FloatArray
from carctl.pipeline import geometry as geo
from carctl.pipeline.speed_profile import (
    CarLimits,
    GripRoom,
    friction_profile,
    grip_profile,
    lap_time,
)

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
    return box_least_squares(sparse.csc_matrix(jac), -kappa0, lo, hi)


def box_least_squares(
    a: sparse.csc_matrix, b: FloatArray, lo: FloatArray, hi: FloatArray, iterations: int = 200
) -> FloatArray:
    """argmin ‖a x − b‖² subject to lo ≤ x ≤ hi, by projected Newton (Bertsekas).

    Each round frees the unknowns that are not held at a bound by their gradient, takes
    the exact Newton step on those (a sparse factorisation of the banded normal matrix)
    and searches back along its projection onto the box. The curvature's Jacobian is
    banded, so a round costs about a millisecond and a few dozen settle a lap, where
    ``scipy.optimize.lsq_linear`` on the dense matrix takes tens of seconds at 800 points
    (its sparse LSMR variant stops short of the answer on this badly conditioned problem).
    """
    h = (a.T @ a).tocsc()
    c = -(a.T @ b)
    n = len(lo)
    x = np.clip(np.zeros(n), lo, hi)
    ridge = sparse.identity(n, format="csc") * 1e-12

    def cost(z: FloatArray) -> float:
        return float(0.5 * z @ (h @ z) + c @ z)

    fx = cost(x)
    for _ in range(iterations):
        g = h @ x + c
        eps = min(1e-6, float(np.linalg.norm(np.clip(x - g, lo, hi) - x)))
        held = ((x <= lo + eps) & (g > 0.0)) | ((x >= hi - eps) & (g < 0.0))
        free = ~held
        d = np.zeros(n)
        if free.any():
            idx = np.flatnonzero(free)
            sub = (h[idx][:, idx] + ridge[idx][:, idx]).tocsc()
            d[idx] = splu(sub).solve(-g[idx])
        t = 1.0
        while True:  # Armijo along the projected path
            xn = np.clip(x + t * d, lo, hi)
            fn = cost(xn)
            if fn <= fx + 1e-4 * float(g @ (xn - x)) or t < 1e-8:
                break
            t *= 0.5
        moved = float(np.abs(xn - x).max())
        x, fx = xn, fn
        if moved < 1e-10:
            break
    return x


@dataclass(frozen=True)
class Extra:
    """Clearance (m) beyond the keep-out to the left and the right wall, per corridor point."""

    left: FloatArray
    right: FloatArray


def min_curvature_line(
    corridor: Corridor,
    keep_out: float,
    iterations: int = 3,
    extra: Extra | None = None,
    start: FloatArray | None = None,
) -> FloatArray:
    """The closed minimum-curvature line that stays ``keep_out`` m (plus ``extra``) from
    the walls, starting from the centre line or from ``start``.

    Each round takes the line so far, evenly resampled, as the reference, so the held first
    differences stay those of an evenly spaced line. Where the corridor is narrower than
    twice ``keep_out`` the line keeps to its middle.
    """
    centre_normals = normals(corridor.center)
    if start is None:
        line = geo.smooth_loop(corridor.center, 0.1 / _spacing(corridor))
        spacing: tuple[float, ...] = QP_SPACING
    else:
        line, spacing = start, QP_SPACING[-1:]
    n = len(corridor.center)
    more = extra or Extra(np.zeros(n), np.zeros(n))
    for k in range(max(1, iterations)):
        ref = geo.resample_loop(line, spacing[min(k, len(spacing) - 1)])
        near = _nearest_index(corridor.center, ref)
        # Where the reference lies across the corridor sets how far it may move each way.
        shift = np.einsum("ij,ij->i", ref - corridor.center[near], centre_normals[near])
        hi = corridor.width_left[near] - shift - keep_out - more.left[near]
        lo = -(corridor.width_right[near] + shift - keep_out - more.right[near])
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


def plan_speeds(
    path: FloatArray, mu: float, limits: CarLimits, grip: GripRoom | None = None
) -> Raceline:
    """The speed profile along ``path`` (any closed line): the plain friction circle at
    ``mu`` (as ``carctl track info``), or the tyres' room of ``grip`` when given."""
    smooth, kappa, ds = path_curvature(path)
    if grip is None:
        v = friction_profile(kappa, ds, mu, limits)
    else:
        v = grip_profile(kappa, ds, limits, grip)
    return Raceline(smooth, kappa, v, ds, mu)


def plan_raceline(
    corridor: Corridor,
    keep_out: float,
    mu: float,
    limits: CarLimits,
    iterations: int = 3,
    grip: GripRoom | None = None,
) -> Raceline:
    """Corridor → minimum-curvature line ``keep_out`` m from the walls → speed profile."""
    line = min_curvature_line(corridor, keep_out, iterations)
    return plan_speeds(line, mu, limits, grip)
