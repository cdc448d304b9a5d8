"""Least squares over simulated rollouts of recorded segments.

Unknowns: the constants of :data:`~carctl.sysid.model.PARAMS` (shared by every segment)
and, per segment, the car's speed, sideways speed and yaw rate at its first scan (only
guessed from the data). Residuals, each divided by what the measurement is good for:
the model's LiDAR pose against the scan-matched one at every scan (1 cm, 0.004 rad), and
its wheel speed against the VESC's (0.03 m/s). ``scipy.optimize.least_squares`` (trust
region, a soft-L1 loss against the odd bad match, finite differences with the Jacobian's
sparsity: a segment's own unknowns touch only its rows). The cost is not convex in the
actuation delay, so the full fit starts from the best cell of a coarse grid over it
(:func:`search_start`).

The uncertainty of each constant is from the Jacobian at the solution: a sandwich
covariance that counts the residuals' correlation in time (:mod:`carctl.sysid.uncertainty`;
scan matching's errors are correlated, and s²(JᵀJ)⁻¹ was 3-20 times too small). A constant
the drive does not show keeps its configured value and is reported as such: one whose
uncertainty is as large as itself, and a tyre friction whose axle the fitted model never
drove at its limit (below it the motion hardly depends on the friction, whatever σ says).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context

import numpy as np
from scipy.optimize import least_squares

from carctl.config import CarConfig, SimConfig
from carctl.messages import FloatArray
from carctl.pipeline.race import se2
from carctl.sysid.model import PARAMS, Param, configs, current_values, rollout
from carctl.sysid.motion import Segment
from carctl.sysid.uncertainty import Correlation, Series, covariance

SIGMA_POS = 0.01  # m
SIGMA_YAW = 0.004  # rad
SIGMA_SPEED = 0.03  # m/s
UNIDENTIFIED = 0.5  # relative uncertainty beyond which a constant is not identified
AT_LIMIT = 1.0  # a tyre's demand over what it has (model.tyre_use): at or past its limit
MIN_AT_LIMIT = 0.1  # s an axle must spend at its limit for its friction to be shown
AXLES = {"mu": 0, "rear_grip": 1}  # which axle's slides show which friction constant


@dataclass(frozen=True)
class FitOptions:
    max_nfev: int = 60  # least-squares iterations (function evaluations of the trust region)
    workers: int = 1  # processes computing the Jacobian's columns (1: this one)
    # Constants to fit (names of PARAMS); None: all. The rest keep the configured value
    # (a car whose brakes are known, or a test that fits one part at a time).
    free: tuple[str, ...] | None = None
    # The start search: the delay held at each of these multiples of its configured value
    # while a short fit (search_nfev evaluations) moves the rest; the full fit starts from
    # the cell of lowest cost. Empty: one start, from the configuration.
    delay_grid: tuple[float, ...] = (0.6, 0.8, 1.0, 1.2, 1.4)
    search_nfev: int = 12


@dataclass
class FitResult:
    values: dict[str, float]  # fitted (or kept) constants, the delay included
    start: dict[str, float]  # what the fit started from (the configuration)
    sigma: dict[str, float]  # one standard deviation
    identified: dict[str, bool]
    cost: float
    residual_rms: dict[str, float]  # per kind: position (m), yaw (rad), speed (m/s)
    segments: int
    nfev: int
    notes: list[str] = field(default_factory=list)
    # s the fitted model's front and rear tyres spent at their limit over the segments
    at_limit: tuple[float, float] = (0.0, 0.0)
    # the start search: each cell's delay (s) and the cost its short fit reached
    search: list[tuple[float, float]] = field(default_factory=list)
    # σ from the banded autocovariance alone (sigma is at least the segment-clustered one)
    sigma_banded: dict[str, float] = field(default_factory=dict)
    converged: bool = True  # the last least-squares run ended before its evaluation limit


class Problem:
    """The stacked residuals of many segments for one set of free constants."""

    def __init__(
        self,
        segments: Sequence[Segment],
        car: CarConfig,
        sim: SimConfig,
        mount_x: float,
        free: Sequence[Param],
        fixed: dict[str, float],
    ) -> None:
        self.segments = list(segments)
        self.car, self.sim, self.mount_x = car, sim, mount_x
        self.free = list(free)
        self.fixed = dict(fixed)
        self.n_global = len(self.free)
        sizes = [3 * (len(s.scan_t) - 1) + len(s.vesc_t) for s in self.segments]
        self.rows = np.concatenate(([0], np.cumsum(sizes))).astype(int)

    # ---- packing ----------------------------------------------------------------------

    def pack(self, values: dict[str, float], states: FloatArray) -> FloatArray:
        g = [values[p.name] / p.scale for p in self.free]
        return np.concatenate((np.asarray(g, dtype=np.float64), states.ravel()))

    def unpack(self, z: FloatArray) -> tuple[dict[str, float], FloatArray]:
        values = dict(self.fixed)
        for p, x in zip(self.free, z[: self.n_global], strict=True):
            values[p.name] = float(x) * p.scale
        return values, z[self.n_global :].reshape(-1, 3)

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        lo = [p.lo / p.scale for p in self.free] + [-20.0, -5.0, -20.0] * len(self.segments)
        hi = [p.hi / p.scale for p in self.free] + [20.0, 5.0, 20.0] * len(self.segments)
        return np.array(lo), np.array(hi)

    def diff_steps(self) -> FloatArray:
        """Relative finite-difference steps: the delay's is 0.2 ms, so a difference
        spans more than the rounding of a sub-step to the commands' moments."""
        steps = np.full(self.n_global + 3 * len(self.segments), 1e-6)
        for i, p in enumerate(self.free):
            if p.name == "actuation_delay":
                steps[i] = 0.01
        return steps

    # ---- residuals --------------------------------------------------------------------

    def residuals(self, z: FloatArray) -> FloatArray:
        values, states = self.unpack(z)
        car, sim = configs(self.car, self.sim, values)
        parts = [
            segment_residuals(seg, car, sim, tuple(states[i]), self.mount_x)
            for i, seg in enumerate(self.segments)
        ]
        return np.concatenate(parts) if parts else np.zeros(0)


def segment_residuals(
    seg: Segment,
    car: CarConfig,
    sim: SimConfig,
    start: tuple[float, ...],
    mount_x: float,
) -> FloatArray:
    """Pose errors at every scan after the first (x, y, yaw interleaved), then the wheel
    speed errors, each in units of its measurement's uncertainty."""
    r = rollout(seg, car, sim, (start[0], start[1], start[2]), mount_x)
    n = len(seg.scan_t) - 1
    pose = np.empty((n, 3))
    got = r.lidar[1:]
    if len(got) < n:  # the rollout ended early (never happens with complete data)
        got = np.vstack((got, np.repeat(got[-1:], n - len(got), axis=0)))
    pose[:, :2] = (got[:, :2] - seg.lidar[1:, :2]) / SIGMA_POS
    pose[:, 2] = _wrap(got[:, 2] - seg.lidar[1:, 2]) / SIGMA_YAW
    speed = (r.erpm - seg.vesc_erpm) / (SIGMA_SPEED * car.speed_to_erpm_gain)
    return np.concatenate((pose.ravel(), speed))


def _wrap(a: FloatArray) -> FloatArray:
    out: FloatArray = (a + math.pi) % (2.0 * math.pi) - math.pi
    return out


def initial_states(segments: Sequence[Segment]) -> FloatArray:
    return np.array([[s.vx0, s.vy0, s.r0] for s in segments], dtype=np.float64)


def erpm_gain_guess(segments: Sequence[Segment], fallback: float) -> float:
    """ERPM per m/s from the wheel speeds against the scan-matched forward speed."""
    num = den = 0.0
    for seg in segments:
        dt = np.diff(seg.scan_t)
        fwd = np.array(
            [se2.between(seg.lidar[i], seg.lidar[i + 1])[0] for i in range(len(dt))]
        ) / np.maximum(dt, 1e-6)
        mid = 0.5 * (seg.scan_t[1:] + seg.scan_t[:-1])
        erpm = np.interp(mid, seg.vesc_t, seg.vesc_erpm)
        num += float(np.dot(erpm, fwd))
        den += float(np.dot(fwd, fwd))
    return num / den if den > 1e-6 else fallback


class Jacobian:
    """Forward differences of :meth:`Problem.residuals`, one column per constant and one
    per kind of segment state (a segment's state touches only its own rows, so all
    segments' speeds are stepped at once): 3 + the constants' evaluations, each in its
    own process when there are workers."""

    def __init__(self, problem: Problem, workers: int) -> None:
        self.problem = problem
        self.steps = problem.diff_steps()
        self._cache: tuple[bytes, FloatArray] | None = None
        self._pool: ProcessPoolExecutor | None = None
        if workers > 1:
            self._pool = ProcessPoolExecutor(
                workers, mp_context=get_context("spawn"), initializer=_adopt, initargs=(problem,)
            )

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None

    def residuals(self, z: FloatArray) -> FloatArray:
        key = z.tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        r = self.problem.residuals(z)
        self._cache = (key, r)
        return r

    def __call__(self, z: FloatArray) -> FloatArray:
        p = self.problem
        f0 = self.residuals(z)
        ng = p.n_global
        probes: list[FloatArray] = []
        hs: list[FloatArray] = []
        for i in range(ng):
            h = np.zeros_like(z)
            h[i] = self.steps[i] * max(1.0, abs(z[i]))
            probes.append(z + h)
            hs.append(h)
        for k in range(3):
            h = np.zeros_like(z)
            idx = ng + k + 3 * np.arange(len(p.segments))
            h[idx] = self.steps[idx] * np.maximum(1.0, np.abs(z[idx]))
            probes.append(z + h)
            hs.append(h)
        if self._pool is not None:
            values = list(self._pool.map(_evaluate, probes))
        else:
            values = [p.residuals(x) for x in probes]
        jac = np.zeros((len(f0), len(z)))
        for i in range(ng):
            jac[:, i] = (values[i] - f0) / hs[i][i]
        for k in range(3):
            diff = values[ng + k] - f0
            for s in range(len(p.segments)):
                a, b = int(p.rows[s]), int(p.rows[s + 1])
                c = ng + 3 * s + k
                jac[a:b, c] = diff[a:b] / hs[ng + k][c]
        return jac


_WORKER: Problem | None = None


def _adopt(problem: Problem) -> None:
    global _WORKER
    _WORKER = problem


def _evaluate(z: FloatArray) -> FloatArray:
    assert _WORKER is not None
    return _WORKER.residuals(z)


def _solve(
    problem: Problem, z0: FloatArray, opts: FitOptions, max_nfev: int | None = None
) -> tuple[FloatArray, float, FloatArray, int, bool]:
    """The solution, the objective there (the soft-L1 cost, doubled: the sum of squares
    where no residual is an outlier), the Jacobian, the evaluations used and whether it
    converged (not stopped by the evaluation limit)."""
    lo, hi = problem.bounds()
    z0 = np.clip(z0, lo + 1e-9, hi - 1e-9)
    jacobian = Jacobian(problem, opts.workers)
    try:
        res = least_squares(
            jacobian.residuals,
            z0,
            jac=jacobian,
            bounds=(lo, hi),
            method="trf",
            loss="soft_l1",
            f_scale=3.0,
            x_scale="jac",
            max_nfev=opts.max_nfev if max_nfev is None else max_nfev,
            xtol=1e-10,
            ftol=1e-10,
        )
    finally:
        jacobian.close()
    return res.x, 2.0 * float(res.cost), np.asarray(res.jac), int(res.nfev), res.status > 0


@dataclass
class Start:
    """Where the full fit starts: the constants, the segments' states, and how it was
    chosen (each searched cell's delay and cost)."""

    values: dict[str, float]
    states: FloatArray
    cells: list[tuple[float, float]]
    nfev: int


def search_start(problem: Problem, start: Start, opts: FitOptions) -> Start:
    """The delay held on a coarse grid, a short fit of everything else in each cell, the
    cell of lowest cost kept.

    The cost is far from convex in the delay: a delay off by 40 % can be made up for by
    the servo rate, the brakes and the speed loop together, and a single start from the
    configuration fell into that valley (a simulated car's delay fitted 41 % off, the cost
    there 100 times the truth's). Inside a cell the rest is smooth enough for least
    squares; the full fit, the delay free again, finishes from the best cell. Deterministic
    and bounded: len(delay_grid) × search_nfev evaluations."""
    names = [p.name for p in problem.free]
    if "actuation_delay" not in names or not opts.delay_grid:
        return start
    delay = next(p for p in problem.free if p.name == "actuation_delay")
    rest = [p for p in problem.free if p.name != "actuation_delay"]
    centre = start.values[delay.name] if start.values[delay.name] > 0 else delay.scale
    best: tuple[float, dict[str, float], FloatArray] | None = None
    cells: list[tuple[float, float]] = []
    nfev = start.nfev
    for factor in opts.delay_grid:
        held = min(max(centre * factor, delay.lo), delay.hi)
        cell = Problem(
            problem.segments,
            problem.car,
            problem.sim,
            problem.mount_x,
            rest,
            {**problem.fixed, delay.name: held},
        )
        z, cost, _, n, _ = _solve(
            cell, cell.pack(start.values, start.states), opts, opts.search_nfev
        )
        nfev += n
        cells.append((held, cost))
        if best is None or cost < best[0]:
            values, states = cell.unpack(z)
            best = (cost, values, states)
    assert best is not None
    return Start(best[1], best[2], cells, nfev)


def _search_note(cells: Sequence[tuple[float, float]], chosen: float) -> str:
    shown = ", ".join(f"{d * 1000:.1f} ms {c:.4g}" for d, c in cells)
    return f"start search over the delay (cost per cell): {shown}; from {chosen * 1000:.1f} ms"


KINDS = ("x", "y", "yaw", "wheel speed")


def residual_series(problem: Problem) -> list[Series]:
    """Each segment's residual rows by kind, in time order: x, y, yaw at every scan after
    the first (interleaved in the vector), then the wheel speeds."""
    out = []
    for i, seg in enumerate(problem.segments):
        a, b = int(problem.rows[i]), int(problem.rows[i + 1])
        n_pose = 3 * (len(seg.scan_t) - 1)
        for k in range(3):
            out.append(Series(k, np.arange(a + k, a + n_pose, 3)))
        out.append(Series(3, np.arange(a + n_pose, b)))
    return out


@dataclass
class Sigmas:
    sigma: dict[str, float]  # what is reported
    banded: dict[str, float]  # the banded estimate alone, before the segments' floor
    found: dict[int, Correlation]


def _sigmas(problem: Problem, z: FloatArray, jac: FloatArray) -> Sigmas:
    """One standard deviation of each free constant: the sandwich covariance of
    :mod:`carctl.sysid.uncertainty`, which counts the residuals' correlation in time (the
    segments' own unknowns included, so their correlation with the constants counts),
    and at least the covariance with each segment as one independent cluster."""
    r = problem.residuals(z)
    groups = [np.arange(problem.rows[i], problem.rows[i + 1]) for i in range(len(problem.segments))]
    series = residual_series(problem)
    try:
        cov, found = covariance(jac, r, series, groups)
        banded, _ = covariance(jac, r, series)
    except np.linalg.LinAlgError:
        inf = {p.name: math.inf for p in problem.free}
        return Sigmas(inf, dict(inf), {})

    def per_constant(c: FloatArray) -> dict[str, float]:
        return {
            p.name: math.sqrt(float(c[i, i])) * p.scale if c[i, i] > 0 else math.inf
            for i, p in enumerate(problem.free)
        }

    return Sigmas(per_constant(cov), per_constant(banded), found)


def _raised_note(sig: Sigmas) -> str:
    """Which σ the segments taken as clusters raised, and by how much."""
    parts = [
        f"{p.label} ×{sig.sigma[p.name] / sig.banded[p.name]:.1f}"
        for p in PARAMS
        if p.name in sig.sigma
        and math.isfinite(sig.sigma[p.name])
        and sig.banded[p.name] > 0
        and sig.sigma[p.name] > 1.05 * sig.banded[p.name]
    ]
    return "± raised by the segments taken as clusters: " + ", ".join(parts) if parts else ""


def _correlation_note(found: dict[int, Correlation]) -> str:
    parts = [
        f"{KINDS[k]} over {c.lags} samples (variance ×{c.inflation:.1f})"
        for k, c in sorted(found.items())
        if c.lags > 0
    ]
    if not parts:
        return ""
    return "± counts correlated errors: " + ", ".join(parts)


def time_at_limit(problem: Problem, z: FloatArray) -> tuple[float, float]:
    """Seconds the model's front and rear tyres spend at their limit over the segments,
    driven with the solution ``z``: the friction of an axle that never got there is not
    shown by the data, whatever its σ says (a tyre below its limit hardly depends on it)."""
    values, states = problem.unpack(z)
    car, sim = configs(problem.car, problem.sim, values)
    total = np.zeros(2)
    for i, seg in enumerate(problem.segments):
        st = states[i]
        r = rollout(seg, car, sim, (float(st[0]), float(st[1]), float(st[2])), problem.mount_x)
        dt = np.diff(r.speed_t, append=r.speed_t[-1])
        total += ((r.use >= AT_LIMIT) * dt[:, None]).sum(axis=0)
    return float(total[0]), float(total[1])


def _judge(
    free: Sequence[Param],
    fitted: dict[str, float],
    sigma: dict[str, float],
    at_limit: tuple[float, float],
    notes: list[str],
) -> tuple[dict[str, bool], list[str]]:
    """Which constants the drive shows (σ under half the value; a friction also needs its
    axle at the limit), and the frictions ruled out by the time at the limit alone."""
    identified = {
        p.name: math.isfinite(sigma[p.name])
        and sigma[p.name] < UNIDENTIFIED * max(abs(fitted[p.name]), 0.1 * p.scale)
        for p in free
    }
    not_shown = []  # frictions the tyres never took to their limit: free, then not reported
    for name, axle in AXLES.items():
        if name in identified and at_limit[axle] < MIN_AT_LIMIT and identified[name]:
            identified[name] = False
            not_shown.append(name)
            side = "front" if axle == 0 else "rear"
            notes.append(
                f"the {side} tyres were at their limit for {at_limit[axle]:.2f} s "
                f"(< {MIN_AT_LIMIT} s): their friction is not shown"
            )
    if any(not identified[p.name] for p in free):
        notes.append(
            "not shown by these drives, kept as configured: "
            + ", ".join(p.label for p in free if not identified[p.name])
        )
    return identified, not_shown


def fit(
    segments: Sequence[Segment],
    car: CarConfig,
    sim: SimConfig,
    mount_x: float,
    opts: FitOptions | None = None,
) -> FitResult:
    """Fit the constants to ``segments``, starting from ``car`` and ``sim``."""
    opts = opts or FitOptions()
    if not segments:
        raise ValueError("no segments to fit")
    start = current_values(car, sim)
    values = dict(start)
    values["speed_to_erpm_gain"] = erpm_gain_guess(segments, car.speed_to_erpm_gain)
    unknown = set(opts.free) - {p.name for p in PARAMS} if opts.free is not None else set()
    if unknown:
        raise ValueError(f"not a fitted constant: {', '.join(sorted(unknown))}")
    free = [p for p in PARAMS if opts.free is None or p.name in opts.free]
    held = {p.name: start[p.name] for p in PARAMS if p not in free}
    notes: list[str] = []
    states = initial_states(segments)
    problem = Problem(segments, car, sim, mount_x, free, held)
    begin = search_start(problem, Start(values, states, [], 0), opts)
    if begin.cells:
        notes.append(_search_note(begin.cells, begin.values["actuation_delay"]))
    z, _, jac, nfev, converged = _solve(problem, problem.pack(begin.values, begin.states), opts)
    nfev += begin.nfev
    sig = _sigmas(problem, z, jac)
    sigma, banded = sig.sigma, sig.banded
    fitted, states = problem.unpack(z)
    at_limit = time_at_limit(problem, z)
    identified, not_shown = _judge(free, fitted, sigma, at_limit, notes)
    # A constant σ says the drive does not show is held at its configuration and the rest
    # fitted again. A friction only the time at the limit rules out stays free in that
    # fit, a nuisance: near its limit a tyre still depends on it, and holding it at a
    # wrong value moved the delay and the drag of a simulated car by 6 % to make up for it.
    lost = [p for p in free if not identified[p.name] and p.name not in not_shown]
    if lost:
        keep = [p for p in free if p not in lost]
        fixed = {**held, **{p.name: start[p.name] for p in lost}}
        problem2 = Problem(segments, car, sim, mount_x, keep, fixed)
        z2, _, jac, n, converged = _solve(problem2, problem2.pack(fitted, states), opts)
        nfev += n
        sig = _sigmas(problem2, z2, jac)
        sigma.update(sig.sigma)
        banded.update(sig.banded)
        fitted, states = problem2.unpack(z2)
    fitted.update({name: start[name] for name in not_shown})
    if not converged:
        notes.append(f"the fit stopped at its limit of {opts.max_nfev} evaluations")
    notes += [n for n in (_correlation_note(sig.found), _raised_note(sig)) if n]
    # The figures are those of what is reported (a friction not shown at its configuration).
    problem = Problem(segments, car, sim, mount_x, [], fitted)
    z = problem.pack(fitted, states)
    r = problem.residuals(z)
    return FitResult(
        values=fitted,
        start=start,
        sigma=sigma,
        identified=identified,
        cost=float(np.sum(r**2)),
        residual_rms=residual_rms(problem, z),
        segments=len(segments),
        nfev=nfev,
        notes=notes,
        at_limit=at_limit,
        search=begin.cells,
        sigma_banded=banded,
        converged=converged,
    )


def residual_rms(problem: Problem, z: FloatArray) -> dict[str, float]:
    """RMS of the unweighted errors: position (m), yaw (rad), wheel speed (m/s)."""
    values, states = problem.unpack(z)
    car, sim = configs(problem.car, problem.sim, values)
    pos, yaw, spd = [], [], []
    for i, seg in enumerate(problem.segments):
        res = segment_residuals(seg, car, sim, tuple(states[i]), problem.mount_x)
        n = 3 * (len(seg.scan_t) - 1)
        p = res[:n].reshape(-1, 3)
        pos.append(np.hypot(p[:, 0], p[:, 1]) * SIGMA_POS)
        yaw.append(p[:, 2] * SIGMA_YAW)
        spd.append(res[n:] * SIGMA_SPEED)
    cat = np.concatenate
    return {
        "position_m": float(np.sqrt(np.mean(cat(pos) ** 2))) if pos else math.nan,
        "yaw_rad": float(np.sqrt(np.mean(cat(yaw) ** 2))) if yaw else math.nan,
        "speed_mps": float(np.sqrt(np.mean(cat(spd) ** 2))) if spd else math.nan,
    }
