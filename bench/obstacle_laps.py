"""Obstacle avoidance figures of issue 7: every placement seed of ``auto:N`` boxes, with
``use_obstacle_avoidance``, in fast mode; one table row per seed and a summary.

    .venv/bin/python bench/obstacle_laps.py                       # seed track, auto:4, 10 laps
    .venv/bin/python bench/obstacle_laps.py --track Spielberg --boxes 12 --laps 3
    .venv/bin/python bench/obstacle_laps.py --workers 2           # two simulators at once
    .venv/bin/python bench/obstacle_laps.py --first-seed 10       # placement seeds 10..19
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TRACKS = ROOT.parent / "shared" / "tracks" / "f1tenth_racetracks"
CARCTL = ROOT / ".venv" / "bin" / "carctl"


def run(track: str, boxes: int, seed: int, laps: int, extra: list[str]) -> dict[str, object]:
    path = track if track == "seed" else str(TRACKS / f"{track}_centerline.csv")
    cmd = [str(CARCTL), "sim", "--headless", "--json", "--laps", str(laps), "--track", path]
    cmd += ["--obstacles", f"auto:{boxes}:{seed}"]
    cmd += ["--set", "wall_following.use_obstacle_avoidance=true", *extra]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed: {done.stderr.strip()}")
    result: dict[str, object] = json.loads(done.stdout)
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--track", default="seed")
    ap.add_argument("--boxes", type=int, default=4)
    ap.add_argument("--laps", type=int, default=10)
    ap.add_argument("--seeds", type=int, default=10, help="how many placement seeds")
    ap.add_argument("--first-seed", type=int, default=0, help="the first placement seed")
    ap.add_argument("--set", action="append", default=[], help="extra --set NAME=VALUE")
    ap.add_argument("--workers", type=int, default=1, help="simulator processes at once")
    args = ap.parse_args()
    extra = [x for s in args.set for x in ("--set", s)]
    print(f"{args.track}, auto:{args.boxes}, {args.laps} laps, use_obstacle_avoidance")
    print("| seed | laps done | crashes | safety trips | avg lap s | v_max m/s | v_avg m/s |")
    print("|---|---|---|---|---|---|---|")
    clean = tripped = 0
    averages: list[float] = []
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    # Each run is its own process (the simulator is deterministic per seed), so running
    # several at once changes no result; map still yields the rows in seed order.
    with ThreadPoolExecutor(max_workers=max(1, args.workers)) as pool:
        runs = pool.map(lambda seed: run(args.track, args.boxes, seed, args.laps, extra), seeds)
        for seed, r in zip(seeds, runs, strict=True):
            laps = [float(x) for x in r["laps"]]  # type: ignore[attr-defined]
            avg = statistics.fmean(laps) if laps else float("nan")
            crashed = int(r["crashes"])  # type: ignore[call-overload]
            trips = int(r["safety_trips"]["count"])  # type: ignore[index]
            tripped += trips
            clean += crashed == 0 and len(laps) == args.laps
            if laps:
                averages.append(avg)
            print(
                f"| {seed} | {len(laps)} | {crashed} | {trips} | {avg:.2f} | {r['v_max']:.2f} | "
                f"{r['v_avg']:.2f} |",
                flush=True,
            )
    mean = statistics.fmean(averages) if averages else float("nan")
    print(
        f"\n{clean}/{args.seeds} placements without a crash over {args.laps} laps; "
        f"{tripped} safety trips; mean lap {mean:.2f} s"
    )


if __name__ == "__main__":
    main()
