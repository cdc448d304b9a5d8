"""Latency of the recognition chain on 1081-beam simulator scans (p50/p99 in ms per stage).

points → voxels → DBSCAN → walls, on the seed track's start scan and on the same scan with
clutter (2 % spurious returns, 5 % dropouts) and on scans at a few poses around the lap;
recognition plus the current WF5 step (an upper bound of the whole chain); and
scikit-learn's DBSCAN on the same voxels, the reason ``carctl/pipeline/clusters.py``
has its own. The budget for the whole chain including WF5 is p99 <= 2.5 ms.

    .venv/bin/python bench/bench_recognition.py [--n 2000] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from carctl.config import Config
from carctl.messages import Scan
from carctl.params import LiveParams
from carctl.pipeline.points import scan_to_points
from carctl.pipeline.recognition import recognise
from carctl.pipeline.timing import RecordingProbe, restamped
from carctl.pipeline.voxels import voxelise
from carctl.sim.clutter import Clutter
from carctl.sim.track import load_track
from carctl.sim.world import World


def scans() -> dict[str, Scan]:
    """The start scan, the start scan with clutter, and scans at poses spread over the lap."""
    world = World(load_track("seed"), Config(), seed=0)
    out = {"start": world.scan()}
    clutter = Clutter(np.random.default_rng(0), spurious=0.02, dropout=0.05)
    clean = out["start"]
    cluttered = clutter.apply(clean.ranges, clean.angles, world.lidar_pose())
    out["start+clutter"] = Scan(
        cluttered, clean.angle_min, clean.angle_increment, clean.stamp, clean.range_min
    )
    track = world.track
    n = track.centerline.shape[0]
    for k in (n // 4, n // 2, 3 * n // 4):
        x, y = (float(v) for v in track.centerline[k])
        nx, ny = (float(v) for v in track.centerline[(k + 1) % n])
        yaw = float(np.arctan2(ny - y, nx - x))
        ranges = world.noise.apply(world.lidar.cast(x, y, yaw), world.lidar.geometry)
        out[f"lap@{k}"] = Scan(ranges, clean.angle_min, clean.angle_increment, 0.0)
    return out


def _pct(values: list[float]) -> dict[str, float]:
    arr = np.asarray(values) * 1e3
    return {"p50": float(np.percentile(arr, 50)), "p99": float(np.percentile(arr, 99))}


def time_chain(scan: Scan, params: LiveParams, n: int) -> dict[str, object]:
    """p50/p99 of points, each recognition stage and the total, over ``n`` runs."""
    wf = params.wall_following
    probe = RecordingProbe()
    totals: list[float] = []
    clock = time.perf_counter
    for k in range(n + 20):
        t0 = clock()
        probe.start()
        points = scan_to_points(scan, wf.usable_laser_range, wf.max_laser_range)
        probe.mark("points")
        rec = recognise(points, params, probe)
        totals.append(clock() - t0)
        if k == 19:  # warm-up done
            probe.samples.clear()
            totals.clear()
    out: dict[str, object] = dict(_pct(totals))
    out["stages"] = {name: _pct(v) for name, v in probe.samples.items()}
    out["voxels"] = rec.voxels.n
    out["clusters"] = rec.clusters.n_clusters
    out["left"], out["right"] = rec.left.n, rec.right.n
    out["obstacles"] = len(rec.obstacles)
    return out


def time_with_wf5(scan: Scan, params: LiveParams, n: int) -> dict[str, float]:
    """Recognition plus today's WF5 step on the same scan: an upper bound of the whole chain.

    WF5 still splits its walls itself (its ``use_voxel`` mode is not wired yet), so this
    counts its own points and wall split too; with the integration they are replaced.
    """
    from carctl.config import Config
    from carctl.pipeline.base import VehicleEstimate
    from carctl.pipeline.registry import DRIVERS

    driver = DRIVERS["wf5"](Config().car)
    est = VehicleEstimate(speed=5.0)
    wf = params.wall_following
    times: list[float] = []
    for k in range(n + 20):
        timed = restamped(scan, k)
        t0 = time.perf_counter()
        recognise(scan_to_points(timed, wf.usable_laser_range, wf.max_laser_range), params)
        driver.step(timed, params, est)
        if k >= 20:
            times.append(time.perf_counter() - t0)
    return _pct(times)


def time_sklearn(scan: Scan, params: LiveParams, n: int) -> dict[str, float]:
    """scikit-learn's DBSCAN on the same voxels, for comparison with ours."""
    from sklearn.cluster import DBSCAN

    wf, cp = params.wall_following, params.clustering
    points = scan_to_points(scan, wf.usable_laser_range, wf.max_laser_range)
    xy = voxelise(points.x, points.y, params.boxing).xy()
    est = DBSCAN(eps=cp.cluster_epsilon, min_samples=cp.cluster_minimum_points)
    times: list[float] = []
    for _ in range(n):
        t0 = time.perf_counter()
        est.fit(xy)
        times.append(time.perf_counter() - t0)
    return _pct(times)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    params = LiveParams()
    results: dict[str, object] = {}
    for name, scan in scans().items():
        results[name] = time_chain(scan, params, args.n)
    results["recognition+wf5@start"] = time_with_wf5(scans()["start"], params, args.n)
    results["sklearn_dbscan@start"] = time_sklearn(scans()["start"], params, max(200, args.n // 4))
    if args.json:
        print(json.dumps({"latency_ms": results}, indent=2))
        return 0
    for name, res in results.items():
        assert isinstance(res, dict)
        extra = ""
        if "voxels" in res:
            extra = (
                f"  ({res['voxels']} voxels, {res['clusters']} clusters, walls "
                f"{res['left']}/{res['right']}, {res['obstacles']} obstacles)"
            )
        print(f"{name:22} total p50 {res['p50']:.3f} ms  p99 {res['p99']:.3f} ms{extra}")
        for stage, t in res.get("stages", {}).items():
            print(f"  {stage:10} p50 {t['p50']:.4f}  p99 {t['p99']:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
