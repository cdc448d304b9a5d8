"""The fit's uncertainty with correlated measurement errors: a straight-line fit with
known answers, its errors drawn correlated from one sample to the next (as scan
matching's are), many times over. The textbook σ misses the truth far more often than a
standard deviation should; the sandwich of carctl.sysid.uncertainty covers it about as
often as it should."""

from __future__ import annotations

import numpy as np

from carctl.sysid.uncertainty import Series, autocorrelation, covariance

N_SERIES, LENGTH = 12, 60


def _ar1(rng: np.random.Generator, n: int, phi: float) -> np.ndarray:
    e = np.empty(n)
    e[0] = rng.normal()
    for i in range(1, n):
        e[i] = phi * e[i - 1] + np.sqrt(1.0 - phi * phi) * rng.normal()
    return e


def _problem(
    rng: np.random.Generator, phi: float
) -> tuple[np.ndarray, np.ndarray, list[Series], np.ndarray]:
    """Jacobian and residuals at the least-squares solution of y = a + b·t (+ one offset
    per series, like a segment's own starting state) with AR(1) errors."""
    t = np.tile(np.linspace(0.0, 1.5, LENGTH), N_SERIES)
    cols = [np.ones_like(t), t]
    for s in range(N_SERIES):
        own = np.zeros_like(t)
        own[s * LENGTH : (s + 1) * LENGTH] = 1.0
        cols.append(own * (s % 3 == 0))  # some series have their own offset
    jac = np.column_stack([c for c in cols if c.any()])
    y = jac @ np.concatenate(([0.3, -1.2], np.zeros(jac.shape[1] - 2)))
    y = y + np.concatenate([_ar1(rng, LENGTH, phi) for _ in range(N_SERIES)]) * 0.01
    z, *_ = np.linalg.lstsq(jac, y, rcond=None)
    resid = jac @ z - y
    series = [Series(0, np.arange(s * LENGTH, (s + 1) * LENGTH)) for s in range(N_SERIES)]
    return jac, resid, series, z


def _coverage(phi: float, draws: int = 200) -> tuple[float, float]:
    """How often the truth of the slope lies within 1 σ: (textbook, sandwich)."""
    rng = np.random.default_rng(5)
    naive_hits = honest_hits = 0
    for _ in range(draws):
        jac, resid, series, z = _problem(rng, phi)
        m, n = jac.shape
        naive = np.linalg.pinv(jac.T @ jac) * float(resid @ resid) / (m - n)
        cov, _ = covariance(jac, resid, series)
        err = abs(z[1] - (-1.2))
        naive_hits += err <= np.sqrt(naive[1, 1])
        honest_hits += err <= np.sqrt(cov[1, 1])
    return naive_hits / draws, honest_hits / draws


def test_correlated_errors_the_sandwich_covers_the_truth_as_one_sigma_should() -> None:
    naive, honest = _coverage(phi=0.9)
    assert naive < 0.4  # the textbook σ is far too small: it misses most of the time
    assert 0.55 <= honest <= 0.85  # one σ: about 68 %


def test_independent_errors_give_the_textbook_sigma() -> None:
    rng = np.random.default_rng(2)
    jac, resid, series, _ = _problem(rng, phi=0.0)
    m, n = jac.shape
    naive = np.linalg.pinv(jac.T @ jac) * float(resid @ resid) / (m - n)
    cov, found = covariance(jac, resid, series)
    assert found[0].lags <= 1
    ratio = np.sqrt(cov[1, 1] / naive[1, 1])
    assert 1.0 - 1e-9 <= ratio < 1.2
    naive_cov, honest_cov = _coverage(phi=0.0, draws=100)
    assert abs(naive_cov - honest_cov) < 0.1


def test_autocorrelation_of_a_known_series() -> None:
    rng = np.random.default_rng(3)
    e = np.concatenate([_ar1(rng, 400, 0.8) for _ in range(5)])
    series = [Series(0, np.arange(k * 400, (k + 1) * 400)) for k in range(5)]
    rho = autocorrelation(e, series, 0)
    assert rho[0] == 1.0
    assert abs(rho[1] - 0.8) < 0.06 and abs(rho[2] - 0.64) < 0.08


def _shared_between_kinds(rng: np.random.Generator) -> tuple[float, float]:
    """One straight-line fit whose three kinds of residual in each segment carry the same
    error (as x, y and yaw of one scan match do): the error of the slope in units of the
    σ without and with the segments as clusters."""
    kinds = 3
    t = np.tile(np.linspace(0.0, 1.5, LENGTH), N_SERIES * kinds)
    jac = np.column_stack((np.ones_like(t), t))
    shared = [rng.normal(size=LENGTH) * 0.01 for _ in range(N_SERIES)]
    noise = np.concatenate([e for e in shared for _ in range(kinds)])
    y = 0.3 - 1.2 * t + noise
    z, *_ = np.linalg.lstsq(jac, y, rcond=None)
    resid = jac @ z - y
    block = kinds * LENGTH
    series = [
        Series(k, s * block + k * LENGTH + np.arange(LENGTH))
        for s in range(N_SERIES)
        for k in range(kinds)
    ]
    groups = [s * block + np.arange(block) for s in range(N_SERIES)]
    err = abs(z[1] + 1.2)
    banded, _ = covariance(jac, resid, series)
    both, _ = covariance(jac, resid, series, groups)
    return err / float(np.sqrt(banded[1, 1])), err / float(np.sqrt(both[1, 1]))


def test_errors_shared_between_kinds_are_counted_by_the_segment_clusters() -> None:
    rng = np.random.default_rng(9)
    ratios = np.array([_shared_between_kinds(rng) for _ in range(200)])
    banded, both = np.mean(ratios <= 1.0, axis=0)
    assert banded < 0.55  # three copies of one error taken as three: σ √3 too small
    assert 0.58 <= both <= 0.85
    assert np.all(ratios[:, 1] <= ratios[:, 0] + 1e-12)  # the floor never lowers σ
