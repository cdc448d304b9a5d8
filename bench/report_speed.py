"""Report generation time for a 30-minute run (36,000 rows at 50 ms); target <= 5 s.

The run is synthetic but shaped like a real one: the statistics and CSV writer produce
it, so the report reads exactly what the car writes. Run:

    .venv/bin/python bench/report_speed.py [--minutes 30] [--runs 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from datetime import datetime
from pathlib import Path

from carctl.report import generate_report
from carctl.telemetry import CsvLog, TelemetryFrame, TelemetryStats

TARGET_S = 5.0


def write_run(directory: Path, minutes: float, seed: int) -> Path:
    """A lap-like run: speed and steering oscillate, laps every ~20 s."""
    stats = TelemetryStats()
    t = 0.0
    log = CsvLog(
        directory,
        f"bench{seed}",
        datetime(2026, 1, 1, 12, 0, seed),
        clock=lambda: t,
        min_free_bytes=0,
    )
    rows = int(minutes * 60 / 0.05)
    lap_start = 0.0
    lap = 0
    last_lap: float | None = None
    for i in range(rows):
        t = i * 0.05
        phase = t / (20.0 + seed)
        if phase - lap >= 1.0:
            lap += 1
            last_lap, lap_start = t - lap_start, t
        speed = 4.0 + 2.5 * math.sin(2 * math.pi * 4 * phase) + 0.3 * math.sin(7.0 * t)
        frame = TelemetryFrame(
            time=t,
            speed=speed,
            max_speed=speed + 0.8,
            steering=0.3 * math.sin(2 * math.pi * 4 * phase + 1.0),
            erpm=speed * 3465.0,
            drive_mode="AUTONOMOUS",
            safety="ok",
            v_in=12.4 - t / 3600,
            speed_measured=speed * 0.97,
            lap=lap,
            lap_time=last_lap,
            sim_x=10 * math.cos(2 * math.pi * phase),
            sim_y=5 * math.sin(2 * math.pi * phase),
            sim_heading=2 * math.pi * phase,
            sim_speed=speed * 0.98,
        )
        log.write(stats.update(frame))
    log.close()
    path = log.status.files[0]
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--runs", type=int, default=1, help="runs in one report")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        runs = [write_run(directory, args.minutes, seed) for seed in range(args.runs)]
        rows = sum(sum(1 for _ in p.open()) - 1 for p in runs)
        out = directory / "report.html"
        best = math.inf
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            generate_report(runs, out)
            best = min(best, time.perf_counter() - t0)
        size = out.stat().st_size
    result = {
        "rows": rows,
        "runs": args.runs,
        "report_s": round(best, 3),
        "html_bytes": size,
        "target_s": TARGET_S,
        "ok": best <= TARGET_S,
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"{rows} rows in {args.runs} run(s): report in {best:.3f} s "
            f"(best of {args.repeats}), {size / 1e6:.2f} MB HTML, target <= {TARGET_S} s: "
            f"{'ok' if result['ok'] else 'TOO SLOW'}"
        )


if __name__ == "__main__":
    main()
