"""Honest uncertainties for a least-squares fit whose errors are correlated in time.

The textbook covariance s²(JᵀJ)⁻¹ assumes every residual's error independent of the
next. Scan matching's are not: a pose matched against the same keyframe carries that
keyframe's error for many scans, so neighbouring residuals err together, a fit has far
fewer independent measurements than rows, and the textbook σ came out 3–20 times too small.

Here each measurement series (one kind of residual — x, y, yaw, wheel speed — within one
segment, in time order) is taken as stationary with an autocovariance shared by all
segments and estimated from the residuals themselves. The covariance is the sandwich
A⁻¹ M A⁻¹ with A = JᵀJ and M = Jᵀ Ω J, Ω the series' banded autocovariance with Bartlett
weights (Newey–West, pooled over segments). With uncorrelated errors it is the textbook
covariance again; never smaller than it, nor than the covariance with each segment taken as
one independent cluster (which counts any correlation within a segment, between kinds
too, but is noisy with few segments).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from carctl.messages import FloatArray

MAX_LAG = 30  # samples: the longest correlation looked for (0.75 s of scans)
CUT = 0.05  # the lags kept end where the pooled autocorrelation first falls below this


@dataclass(frozen=True)
class Series:
    """Rows of the residual vector that form one time series, and the kind they are."""

    kind: int
    rows: np.ndarray  # indices in time order


@dataclass(frozen=True)
class Correlation:
    """What was found for one kind of residual."""

    lags: int  # autocovariance lags used (0: independent)
    inflation: float  # variance of a mean over a long series against independent errors


def autocorrelation(resid: FloatArray, series: Sequence[Series], kind: int) -> FloatArray:
    """Pooled autocorrelation of one kind's series at lags 0..MAX_LAG (NaN where no
    series is that long)."""
    num = np.zeros(MAX_LAG + 1)
    cnt = np.zeros(MAX_LAG + 1)
    for s in series:
        if s.kind != kind:
            continue
        e = resid[s.rows]
        n = len(e)
        for lag in range(min(MAX_LAG, n - 1) + 1):
            num[lag] += float(np.dot(e[: n - lag], e[lag:]))
            cnt[lag] += n - lag
    with np.errstate(invalid="ignore", divide="ignore"):
        gamma = num / cnt
        out: FloatArray = gamma / gamma[0] if gamma[0] > 0 else np.full(MAX_LAG + 1, np.nan)
    return out


def _band(rho: FloatArray) -> int:
    """How many lags to keep: up to the first below CUT (or the first unknown)."""
    for lag in range(1, len(rho)):
        if not math.isfinite(float(rho[lag])) or rho[lag] < CUT:
            return lag - 1
    return len(rho) - 1


def covariance(
    jac: FloatArray,
    resid: FloatArray,
    series: Sequence[Series],
    groups: Sequence[np.ndarray] = (),
) -> tuple[FloatArray, dict[int, Correlation]]:
    """The sandwich covariance of the fitted unknowns (all columns of ``jac``), and per
    kind of residual the correlation found. With ``groups`` (each segment's rows), each
    variance is at least the segment-clustered one as well (:func:`clustered`)."""
    m, n = jac.shape
    bread: FloatArray = np.asarray(np.linalg.pinv(jac.T @ jac), dtype=np.float64)
    meat = np.zeros((n, n))
    found: dict[int, Correlation] = {}
    covered = np.zeros(m, dtype=bool)
    for kind in sorted({s.kind for s in series}):
        rho = autocorrelation(resid, series, kind)
        rows = np.concatenate([s.rows for s in series if s.kind == kind])
        var = float(np.mean(resid[rows] ** 2)) * m / max(1, m - n)
        lags = _band(rho)
        weights = [1.0 - lag / (lags + 1) for lag in range(lags + 1)]
        found[kind] = Correlation(
            lags, 1.0 + 2.0 * sum(w * float(rho[k]) for k, w in enumerate(weights) if k)
        )
        for s in series:
            if s.kind != kind:
                continue
            covered[s.rows] = True
            js = jac[s.rows]
            meat += var * (js.T @ js)
            for lag in range(1, min(lags, len(s.rows) - 1) + 1):
                cross = js[:-lag].T @ js[lag:]
                meat += var * weights[lag] * float(rho[lag]) * (cross + cross.T)
    rest = ~covered
    if rest.any():  # rows in no series: independent, with the pooled variance
        var = float(np.mean(resid**2)) * m / max(1, m - n)
        meat += var * (jac[rest].T @ jac[rest])
    cov: FloatArray = bread @ meat @ bread
    floor = np.diag(bread) * float(np.sum(resid**2)) / max(1, m - n)
    if len(groups) > 1:
        floor = np.maximum(floor, np.diag(clustered(jac, resid, groups, bread)))
    # Never claim more than the independent-error figure (a negative lag can pull it down)
    # or the clustered one (correlation between kinds, or longer than the band).
    scale = np.sqrt(np.maximum(floor, 0.0) / np.maximum(np.diag(cov), 1e-300))
    scale = np.maximum(scale, 1.0)
    cov = cov * np.outer(scale, scale)
    return cov, found


def clustered(
    jac: FloatArray, resid: FloatArray, groups: Sequence[np.ndarray], bread: FloatArray
) -> FloatArray:
    """The covariance with the segments as independent clusters: whatever the errors do
    within a segment (correlated between kinds, or over the whole segment: a keyframe's
    error is shared by every scan matched against it), only the segments are taken as
    independent of each other. Few clusters make it noisy, so it is a floor under the
    banded estimate, not a replacement; the factor G/(G-1) is the usual small-sample
    correction."""
    n = jac.shape[1]
    meat = np.zeros((n, n))
    for rows in groups:
        score = jac[rows].T @ resid[rows]
        meat += np.outer(score, score)
    g = len(groups)
    out: FloatArray = bread @ meat @ bread * g / max(1, g - 1)
    return out
