"""Per-stage latency of a driver, for ``carctl bench`` and ``bench/bench_drivers.py``.

A driver that wants its stages timed has a ``probe`` attribute and calls
``self.probe.mark("stage")`` after each stage. In normal driving the probe is
:data:`NULL_PROBE`, whose ``mark`` does nothing, so the car pays no timing cost.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np

from carctl.messages import DriveRequest, Scan
from carctl.params import LiveParams
from carctl.pipeline.base import Driver, VehicleEstimate


class Probe(Protocol):
    def start(self) -> None: ...

    def mark(self, stage: str) -> None: ...


class NullProbe:
    """The probe drivers carry while racing: free."""

    def start(self) -> None:
        return None

    def mark(self, stage: str) -> None:
        return None


NULL_PROBE = NullProbe()


class RecordingProbe:
    """Records the time from the previous mark (or ``start``) to each mark, per stage."""

    def __init__(self, clock: Callable[[], float] = time.perf_counter) -> None:
        self._clock = clock
        self._last = clock()
        self.samples: dict[str, list[float]] = {}

    def start(self) -> None:
        self._last = self._clock()

    def mark(self, stage: str) -> None:
        now = self._clock()
        self.samples.setdefault(stage, []).append(now - self._last)
        self._last = now


def _percentiles_ms(values: list[float]) -> dict[str, float]:
    arr = np.asarray(values, dtype=np.float64) * 1e3
    return {"p50": float(np.percentile(arr, 50)), "p99": float(np.percentile(arr, 99))}


def restamped(scan: Scan, k: int) -> Scan:
    """``scan`` as the k-th of a run that repeats it one scan period (25 ms) apart, so a
    driver that keeps time (PID, pass memory) sees time pass."""
    return dataclasses.replace(scan, stamp=scan.stamp + 0.025 * (k + 1))


Chain = tuple[Driver, Scan, LiveParams]
"""A driver, the scan it is timed on and the parameters it runs with."""


def stage_timings(
    driver: Driver,
    scan: Scan,
    params: LiveParams,
    n: int = 1000,
    state: VehicleEstimate | None = None,
    warmup: int = 20,
) -> dict[str, object]:
    """Run ``driver`` on ``scan`` ``n`` times; p50/p99 in ms, total and per stage.

    Returns ``{"p50", "p99", "stages": {STAGE: {"p50", "p99"}}, "n"}`` — the shape of one
    chain in ``carctl bench --json``. Drivers without a ``probe`` report no stages.
    """
    chains = {"chain": (driver, scan, params)}
    return interleaved_timings(chains, n, 1, state, warmup)["chain"]


def interleaved_timings(
    chains: dict[str, Chain],
    n: int,
    rounds: int,
    state: VehicleEstimate | None = None,
    warmup: int = 20,
) -> dict[str, dict[str, object]]:
    """Time each chain in ``rounds`` turns of ``n // rounds`` steps (at least one), taken
    one chain after the other; the shape of :func:`stage_timings` per chain, with
    ``p99_rounds``, the p99 of each turn, when there are several.

    A shared host slows a vCPU in bursts of tens of milliseconds. Back to back, a chain
    timed through a burst reports a p99 the next run does not; in turns, every chain takes
    its share of the bursts, and the pooled p99 is that of the whole run.
    """
    est = state or VehicleEstimate(speed=3.0)
    per_round = max(1, n // rounds)
    timed: dict[str, TimedDriver] = {}
    for name, (driver, scan, params) in chains.items():
        driver.reset()
        for _ in range(warmup):
            driver.step(scan, params, est)
        timed[name] = TimedDriver(driver)
    try:
        for r in range(rounds):
            for name, (_, scan, params) in chains.items():
                for k in range(r * per_round, (r + 1) * per_round):
                    timed[name].step(restamped(scan, k), params, est)
    finally:
        for t in timed.values():
            t.detach()
    return {name: t.summary(rounds) for name, t in timed.items()}


class TimedDriver:
    """A driver that times every step it is given, total and per stage, for latency over
    the scans a real drive produces (``carctl bench``'s lap chains) rather than one scan
    repeated."""

    def __init__(self, driver: Driver, clock: Callable[[], float] = time.perf_counter) -> None:
        self.driver = driver
        self.name = driver.name
        self._clock = clock
        self._probe = RecordingProbe(clock)
        self._old_probe: Probe | None = getattr(driver, "probe", None)
        if self._old_probe is not None:
            driver.probe = self._probe  # type: ignore[attr-defined]
        self.totals: list[float] = []

    def detach(self) -> None:
        """Give the driver back the probe it had (stages are no longer recorded)."""
        if self._old_probe is not None:
            self.driver.probe = self._old_probe  # type: ignore[attr-defined]

    def reset(self) -> None:
        self.driver.reset()

    def step(self, scan: Scan, params: LiveParams, state: VehicleEstimate) -> DriveRequest:
        t0 = self._clock()
        self._probe.start()
        request = self.driver.step(scan, params, state)
        self.totals.append(self._clock() - t0)
        return request

    def summary(self, rounds: int = 1) -> dict[str, object]:
        """The shape of :func:`stage_timings`: ``{"p50", "p99", "stages", "n"}``, and with
        several ``rounds`` ``p99_rounds``, the p99 of each equal share of the steps in turn.
        """
        out: dict[str, object] = dict(_percentiles_ms(self.totals)) if self.totals else {}
        out["stages"] = {name: _percentiles_ms(v) for name, v in self._probe.samples.items()}
        out["n"] = len(self.totals)
        if rounds > 1 and len(self.totals) >= rounds:
            share = len(self.totals) // rounds
            out["p99_rounds"] = [
                _percentiles_ms(self.totals[r * share : (r + 1) * share])["p99"]
                for r in range(rounds)
            ]
        return out
