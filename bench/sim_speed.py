"""Simulator throughput (issue 24): fast-mode real-time factor per driver and track, where
the time goes per component, ray-casting scans/s (seed, Spielberg, Spielberg scaled 3×),
and the start-up of one more trial in a warm process.

    .venv/bin/python bench/sim_speed.py            # the figures of docs/benchmarks.md
    .venv/bin/python bench/sim_speed.py --quick    # one lap, fewer casts
    .venv/bin/python bench/sim_speed.py --json     # one JSON object on stdout

Timing figures depend on what else runs on the machine: compare A/B back to back, and
read the component shares (which move less than the totals) beside them.
"""

from __future__ import annotations

import argparse
import json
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
            loops[f"{tname}/{driver}"] = {
                "realtime_factor": factors[len(factors) // 2],
                "factors": factors,
                "sim_time_s": runs[0]["sim_time_s"],
                "completed": runs[0]["completed"],
            }
    profile = {
        f"{tname}/wf5": component_profile(config, "wf5", laps, track)
        for tname, track in tracks.items()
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
    first = next(iter(tracks.values()))
    t0 = time.perf_counter()
    load_track("seed")
    load_s = time.perf_counter() - t0
    startup = trial_startup_s(config, first, "wf5", 5 if quick else 20)
    startup["load_track_s"] = load_s
    if "Spielberg" in tracks:
        startup["Spielberg"] = trial_startup_s(config, tracks["Spielberg"], "wf5", 5)  # type: ignore[assignment]
    return {
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "laps": laps,
        "closed_loop": loops,
        "profile": profile,
        "ray_casting": casting,
        "trial_startup": startup,
    }


def format_figures(r: dict[str, Any]) -> str:
    lines = [f"Fast-mode closed loop, {r['laps']} laps (median real-time factor)"]
    for key, d in r["closed_loop"].items():
        spread = "–".join(f"{f:.1f}" for f in (d["factors"][0], d["factors"][-1]))
        lines.append(
            f"  {key:<22} {d['realtime_factor']:6.1f}x  ({spread}; {d['sim_time_s']:.1f} sim s,"
            f" {d['completed']} laps)"
        )
    for key, p in r["profile"].items():
        lines.append(f"Component shares, {key} ({p['wall_time_s']:.2f} s wall)")
        for comp, share in sorted(p["share"].items(), key=lambda kv: -kv[1]):
            ms = p["ms_per_sim_s"][comp]
            lines.append(f"  {comp:<12} {100 * share:5.1f} %  {ms:6.2f} ms per simulated s")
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
    args = ap.parse_args(argv)
    report = measure(args.quick, max(1, args.repeat))
    print(json.dumps(report) if args.json else format_figures(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
