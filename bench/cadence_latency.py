"""Latency of one WF5 step timed back to back and at the LiDAR's cadence (40 Hz).

``carctl bench`` runs a driver on the same scan 1,000 times in a row, in ten turns with
the other chains: caches and branch predictors stay warm, and one slow stretch of the
machine (a VM's host taking the core) lands on many samples in a row. On the car the step
runs once per scan and the process waits for the next one in between, which is what this
script times too: a sleep until the next 25 ms mark between steps. Rounds alternate the
two ways, so a slow phase of the machine hits both alike. Run it on the car to see the
figure that matters there.

    .venv/bin/python bench/cadence_latency.py [--chain avoid|voxel|plain] [--steps 400]
        [--rounds 2] [--period 0.025] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from carctl.bench import avoid_params, obstacle_scan, sample_scan, voxel_params  # noqa: E402
from carctl.config import Config  # noqa: E402
from carctl.messages import Scan  # noqa: E402
from carctl.params import LiveParams  # noqa: E402
from carctl.pipeline.base import VehicleEstimate  # noqa: E402
from carctl.pipeline.registry import make_driver  # noqa: E402
from carctl.pipeline.timing import restamped  # noqa: E402


def chain(name: str, config: Config) -> tuple[Scan, LiveParams]:
    """The scan and parameters of one of ``carctl bench``'s WF5 chains."""
    base = LiveParams()
    if name == "avoid":
        return obstacle_scan(config), avoid_params(base)
    if name == "voxel":
        return sample_scan(config), voxel_params(base)
    return sample_scan(config), base


def timed_steps(scan: Scan, params: LiveParams, steps: int, period: float) -> list[float]:
    """Milliseconds per step; with ``period`` > 0 each step starts on the next period mark."""
    config = Config()
    driver = make_driver("wf5", config.car)
    state = VehicleEstimate(speed=3.0)
    out: list[float] = []
    due = time.perf_counter()
    for k in range(steps):
        if period > 0.0:
            due += period
            time.sleep(max(0.0, due - time.perf_counter()))
        stamped = restamped(scan, k)
        t0 = time.perf_counter()
        driver.step(stamped, params, state)
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def summary(ms: list[float]) -> dict[str, float]:
    p50, p90, p99 = np.percentile(np.asarray(ms), [50, 90, 99])
    return {"p50": float(p50), "p90": float(p90), "p99": float(p99), "max": max(ms)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--chain", choices=("avoid", "voxel", "plain"), default="avoid")
    ap.add_argument("--steps", type=int, default=400, help="steps per round and way")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--period", type=float, default=0.025, help="s between scans")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    scan, params = chain(args.chain, Config())
    timed_steps(scan, params, 50, 0.0)  # imports, first-call costs
    ways = {"back_to_back": 0.0, "cadence": args.period}
    samples: dict[str, list[float]] = {way: [] for way in ways}
    for _ in range(args.rounds):
        for way, period in ways.items():
            samples[way] += timed_steps(scan, params, args.steps, period)
    report = {way: summary(ms) for way, ms in samples.items()}
    if args.json:
        print(json.dumps({"chain": args.chain, "period_s": args.period, **report}))
        return 0
    print(f"WF5 chain {args.chain}, {args.rounds} x {args.steps} steps per way (ms)")
    for way, s in report.items():
        print(
            f"  {way:<13} p50 {s['p50']:6.3f}  p90 {s['p90']:6.3f}  "
            f"p99 {s['p99']:6.3f}  max {s['max']:7.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
