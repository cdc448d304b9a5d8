"""Simulator throughput (issue 24): fast-mode real-time factor per driver and track, where
the time goes per component, ray-casting scans/s (seed, Spielberg, Spielberg scaled 3×),
and the start-up of one more trial in a warm process.

    .venv/bin/python bench/sim_speed.py            # the figures of docs/benchmarks.md
    .venv/bin/python bench/sim_speed.py --quick    # one lap, fewer casts
    .venv/bin/python bench/sim_speed.py --json     # one JSON object on stdout
    .venv/bin/python bench/sim_speed.py --kernels numba   # ray casting with the numba kernel

Timing figures depend on what else runs on the machine: compare A/B back to back, and
read the component shares (which move less than the totals) beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

import numpy as np

from carctl.bench import (
    closed_loop,
    component_profile,
    lidar_throughput,
    scaled_track,
    shared_tracks_dir,
    split_segments,
    supervisor_tick_cost,
    trial_startup_s,
)
from carctl.config import Config
from carctl.sim.obstacles import auto_obstacles
from carctl.sim.track import Track, load_track

DRIVERS = ("wf5", "disparity", "wf2")


def _tracks() -> dict[str, Track]:
    out = {"seed": load_track("seed")}
    shared = shared_tracks_dir()
    if shared is not None and (shared / "Spielberg_centerline.csv").exists():
        out["Spielberg"] = load_track(shared / "Spielberg_centerline.csv")
    return out


def measure(quick: bool, repeat: int) -> dict[str, Any]:
    config = Config()
    tracks = _tracks()
    laps = 1 if quick else 3
    loops: dict[str, dict[str, Any]] = {}
    for tname, track in tracks.items():
        for driver in DRIVERS:
            runs = [closed_loop(config, driver, laps, track) for _ in range(repeat)]
            factors = sorted(r["realtime_factor"] for r in runs)
            cpu = sorted(r["cpu_factor"] for r in runs)
            loops[f"{tname}/{driver}"] = {
                "realtime_factor": factors[len(factors) // 2],
                "factors": factors,
                "cpu_factor": cpu[len(cpu) // 2],
                "sim_time_s": runs[0]["sim_time_s"],
                "completed": runs[0]["completed"],
            }
    profile = {
        f"{tname}/wf5": component_profile(config, "wf5", laps, track)
        for tname, track in tracks.items()
    }
    supervisor = {
        tname: supervisor_tick_cost(config, laps, track) for tname, track in tracks.items()
    }
    n_casts = 300 if quick else 3000
    casting: dict[str, dict[str, float]] = {}
    cast_cases: dict[str, tuple[Track, np.ndarray]] = {
        name: (t, t.wall_segments) for name, t in tracks.items()
    }
    shared = shared_tracks_dir()
    if shared is not None and (shared / "Spielberg_centerline.csv").exists():
        spielberg = tracks["Spielberg"]
        big = scaled_track(shared / "Spielberg_centerline.csv", 3.0)
        cast_cases["Spielberg x3 long"] = (big, big.wall_segments)
        walls = spielberg.wall_segments
        # Two more copies of the track beside it: three times the segments, the same
        # walls around the car (a longer track's segment count, Spielberg's density).
        shift = float(np.ptp(walls[:, [0, 2]])) + 10.0
        copies = [walls + np.array([dx, 0.0, dx, 0.0]) for dx in (-shift, 0.0, shift)]
        cast_cases["Spielberg 3 copies"] = (spielberg, np.vstack(copies))
        cast_cases["Spielberg 3x segs"] = (spielberg, split_segments(walls, 3))
        boxes = np.vstack([b.segments() for b in auto_obstacles(spielberg, 100, 0)])
        cast_cases["Spielberg+100 box"] = (spielberg, np.vstack((walls, boxes)))
    for tname, (track, segs) in cast_cases.items():
        rates = sorted(lidar_throughput(track, n_casts, segs) for _ in range(repeat))
        casting[tname] = {
            "scans_per_s": rates[len(rates) // 2],
            "length_m": track.length,
            "segments": float(len(segs)),
        }
    t0 = time.perf_counter()
    load_track("seed")
    load_s = time.perf_counter() - t0
    startup: dict[str, Any] = trial_startup_s("seed", "wf5", 5 if quick else 20)
    startup["load_track_s"] = load_s
    if shared is not None and (shared / "Spielberg_centerline.csv").exists():
        startup["Spielberg"] = trial_startup_s(shared / "Spielberg_centerline.csv", "wf5", 10)
    return {
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "kernels": os.environ.get("CARCTL_KERNELS", "numpy"),
        "laps": laps,
        "closed_loop": loops,
        "profile": profile,
        "supervisor": supervisor,
        "ray_casting": casting,
        "trial_startup": startup,
    }


def format_figures(r: dict[str, Any]) -> str:
    lines = [
        f"Fast-mode closed loop, {r['laps']} laps (median real-time factor),"
        f" ray casting: {r['kernels']}"
    ]
    for key, d in r["closed_loop"].items():
        spread = "–".join(f"{f:.1f}" for f in (d["factors"][0], d["factors"][-1]))
        lines.append(
            f"  {key:<22} {d['realtime_factor']:6.1f}x  ({spread}; {d['cpu_factor']:.1f}x per CPU"
            f" s; {d['sim_time_s']:.1f} sim s, {d['completed']} laps)"
        )
    for key, p in r["profile"].items():
        lines.append(f"Component shares, {key} ({p['wall_time_s']:.2f} s wall)")
        for comp, share in sorted(p["share"].items(), key=lambda kv: -kv[1]):
            ms = p["ms_per_sim_s"][comp]
            lines.append(f"  {comp:<12} {100 * share:5.1f} %  {ms:6.2f} ms per simulated s")
    for key, sup in r.get("supervisor", {}).items():
        lines.append(
            f"Supervisor.step per 10 ms tick, {key}: {sup['us_per_tick']:.1f} us (emergency"
            f" stop {sup['estop_us_per_tick']:.1f} us), {sup['ms_per_sim_s']:.2f} ms per"
            " simulated s"
        )
    lines.append("Ray casting, 1081 beams")
    for key, d in r["ray_casting"].items():
        lines.append(
            f"  {key:<18} {d['scans_per_s']:8.0f} scans/s  ({d['length_m']:.0f} m,"
            f" {d['segments']:.0f} segments)"
        )
    s = r["trial_startup"]
    lines.append(
        f"Trial start-up in a warm process: median {1e3 * s['median_s']:.1f} ms, first"
        f" {1e3 * s['first_s']:.1f} ms, max {1e3 * s['max_s']:.1f} ms (seed);"
        f" load_track(seed) {1e3 * s['load_track_s']:.1f} ms"
    )
    if "Spielberg" in s:
        sp = s["Spielberg"]
        lines.append(
            f"  Spielberg: median {1e3 * sp['median_s']:.1f} ms, first {1e3 * sp['first_s']:.1f} ms"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one lap, fewer casts")
    ap.add_argument("--json", action="store_true", help="JSON on stdout")
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure (median)")
    ap.add_argument(
        "--kernels", choices=("numpy", "numba"), default="numpy", help="ray-casting kernel"
    )
    args = ap.parse_args(argv)
    os.environ["CARCTL_KERNELS"] = args.kernels  # read when each ray caster is built
    report = measure(args.quick, max(1, args.repeat))
    print(json.dumps(report) if args.json else format_figures(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
