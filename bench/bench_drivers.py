"""Per-stage latency of every driver on a realistic scan (p50/p99 in ms).

The scan is the simulator's LiDAR at the seed track's start (1081 beams, noise on), so
the walls, curve detection and fits do the work they do while racing.

    .venv/bin/python bench/bench_drivers.py [--n 2000] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys

from carctl.config import Config
from carctl.messages import Scan
from carctl.params import LiveParams
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.registry import DRIVERS
from carctl.pipeline.timing import stage_timings


def realistic_scans() -> dict[str, Scan]:
    """The simulator's scan at the seed track's start pose (a straight into a left curve)."""
    from carctl.sim.track import load_track
    from carctl.sim.world import World

    config = Config()
    out: dict[str, Scan] = {}
    world = World(load_track(None), config, seed=0)
    out["start"] = world.scan()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    config = Config()
    params = LiveParams()
    scan = realistic_scans()["start"]
    results: dict[str, object] = {}
    for name, factory in DRIVERS.items():
        driver = factory(config.car)
        res = stage_timings(driver, scan, params, args.n, VehicleEstimate(speed=5.0))
        results[name] = res
        if not args.json:
            print(f"{name:10} total p50 {res['p50']:.3f} ms  p99 {res['p99']:.3f} ms")
            stages = res["stages"]
            assert isinstance(stages, dict)
            for stage, t in stages.items():
                print(f"  {stage:10} p50 {t['p50']:.4f}  p99 {t['p99']:.4f}")
    if args.json:
        print(json.dumps({"latency_ms": results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
