"""Per-scan cost of the learned drivers, on scans of a real lap (p50/p99 in ms).

The QL hybrid's budget is 0.3 ms per scan on top of WF5: its features, its forward pass
and the delta. The scans are recorded from one WF5 lap of the seed track, so the cost is
measured on what the car sees while racing, not on one easy scan.

    .venv/bin/python bench/learn_bench.py [--repeat 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable

import numpy as np

from carctl.config import Config
from carctl.learn.episodes import make_pilot
from carctl.messages import Scan
from carctl.params import LiveParams
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.learned.drivers import (
    QL_MODEL,
    ImitationDriver,
    QlDriver,
    forget_models,
    shipped,
)
from carctl.pipeline.learned.features import extract
from carctl.pipeline.wf5 import Wf5Driver
from carctl.runtime.core import OnStep
from carctl.sim.runner import SimSession
from carctl.sim.track import load_track
from carctl.sim.world import World


def lap_scans(config: Config) -> list[tuple[Scan, VehicleEstimate]]:
    track = load_track(None)
    world = World(track, config, seed=0)
    pilot = make_pilot(Wf5Driver(config.car), config, world)
    seen: list[tuple[Scan, VehicleEstimate]] = []
    pilot.core.observers.append(OnStep(lambda i, scan, est, out: seen.append((scan, est))))
    session = SimSession(world, pilot, 1, track_name=track.name, driver_name="wf5")
    while not session.done:
        session.step()
    return seen


def per_scan_ms(
    fn: Callable[[Scan, VehicleEstimate], object],
    scans: list[tuple[Scan, VehicleEstimate]],
    repeat: int,
) -> np.ndarray:
    out = []
    for _ in range(repeat):
        for scan, est in scans:
            t = time.perf_counter()
            fn(scan, est)
            out.append((time.perf_counter() - t) * 1e3)
    return np.asarray(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    config = Config()
    params = LiveParams()
    scans = lap_scans(config)
    forget_models()
    t = time.perf_counter()
    shipped(QL_MODEL)
    load_ms = (time.perf_counter() - t) * 1e3
    wf5 = Wf5Driver(config.car)
    ql = QlDriver(config.car)
    ql.hold = 1  # decide on every scan: the worst case, not the held average
    im = ImitationDriver(config.car)
    spec, net = ql.spec, ql.net
    timings = {
        "wf5": per_scan_ms(lambda s, e: wf5.step(s, params, e), scans, args.repeat),
        "ql": per_scan_ms(lambda s, e: ql.step(s, params, e), scans, args.repeat),
        "ql_features_and_net": per_scan_ms(
            lambda s, e: ql.greedy(extract(s, e.speed, spec)), scans, args.repeat
        ),
        "imitation": per_scan_ms(lambda s, e: im.step(s, params, e), scans, args.repeat),
    }
    report: dict[str, object] = {
        name: {
            "p50": round(float(np.percentile(v, 50)), 4),
            "p99": round(float(np.percentile(v, 99)), 4),
        }
        for name, v in timings.items()
    }
    report["ql_over_wf5_p50_ms"] = round(
        float(np.percentile(timings["ql"], 50) - np.percentile(timings["wf5"], 50)), 4
    )
    report["scans"] = len(scans)
    report["ql_model_load_ms"] = round(load_ms, 2)
    report["ql_layers"] = net.sizes
    if args.json:
        print(json.dumps(report))
    else:
        for key, value in report.items():
            print(f"{key:>22}: {value}")
    budget = 0.3
    extra = report["ql_features_and_net"]
    assert isinstance(extra, dict)
    return 0 if extra["p99"] <= budget else 1


if __name__ == "__main__":
    sys.exit(main())
