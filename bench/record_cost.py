"""What recording costs the car: CPU share at 40 Hz scans, and whether the loop is blocked.

One asyncio loop runs what the runtime runs around a recording: a 40 Hz scan task that
hands each scan (UST-10LX geometry, millimetre ranges as the Hokuyo client produces them,
a few invalid beams) with its estimate and request to ``RunRecorder.on_step``, and a
100 Hz control tick that calls ``on_tick`` with a new VESC state every other tick (50 Hz
polling) and measures how late it wakes. Each phase runs the same loop with the recording
off, then on; the process CPU time (all threads, the writer's included) per wall second
is the share of one core, and the difference between the phases is what recording costs.
The drivers are left out: they cost the same either way.
``.venv/bin/python bench/record_cost.py [--seconds 10] [--rounds 2] [--compression lz4]
[--json]``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from carctl.config import Config  # noqa: E402
from carctl.hw.vesc import VescState  # noqa: E402
from carctl.messages import DriveRequest, Scan  # noqa: E402
from carctl.params import ParamStore  # noqa: E402
from carctl.pipeline.base import VehicleEstimate  # noqa: E402
from carctl.pipeline.step import StepOutcome  # noqa: E402
from carctl.record.recorder import RunRecorder  # noqa: E402
from carctl.runtime.loops import ControlStatus  # noqa: E402
from carctl.sim.track import load_track  # noqa: E402
from carctl.sim.world import World  # noqa: E402

SCAN_DT = 1.0 / 40.0
TICK_DT = 0.01


def _scans(n: int) -> list[np.ndarray]:
    """Realistic ranges: the simulated seed track, noisy, quantised to the sensor's mm."""
    world = World(load_track("seed"), Config(), seed=1)
    out = []
    for _ in range(n):
        r = world.scan_ranges()
        mm = np.round(r * 1000.0)
        out.append(np.where(np.isfinite(mm), mm / 1000.0, np.inf))
    return out


def _vesc(t: float) -> VescState:
    return VescState(15000.0, 4.3, 15.8, 12.0, 8.0, 0.4, 40.0, 35.0, 1234, 5678, 0.1, 2.0, 0, t)


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else 0.0


async def _phase(recorder: RunRecorder, ranges: list[np.ndarray], seconds: float) -> dict[str, Any]:
    loop = asyncio.get_running_loop()
    late: list[float] = []
    step_ms: list[float] = []
    tick_ms: list[float] = []
    stop = loop.time() + seconds

    async def scans() -> None:
        i = 0
        next_t = loop.time()
        while loop.time() < stop:
            t = loop.time()
            scan = Scan(ranges[i % len(ranges)], -2.356194490192345, 0.004363323129985824, t)
            req = DriveRequest(4.0, 0.05, t, 6.0, "corner")
            t0 = time.perf_counter()
            recorder.on_step(i, scan, VehicleEstimate(4.0, 0.04), StepOutcome("wf5", req))
            step_ms.append((time.perf_counter() - t0) * 1e3)
            i += 1
            next_t += SCAN_DT
            await asyncio.sleep(max(0.0, next_t - loop.time()))

    async def ticks() -> None:
        n = 0
        next_t = loop.time()
        vesc = _vesc(next_t)
        while loop.time() < stop:
            now = loop.time()
            late.append((now - next_t) * 1e3)
            if n % 2 == 0:
                vesc = _vesc(now)
            status = ControlStatus("AUTONOMOUS", "driving", 4.0, 0.04, True, False, now)
            t0 = time.perf_counter()
            recorder.on_tick(None, vesc, status)
            tick_ms.append((time.perf_counter() - t0) * 1e3)
            n += 1
            next_t += TICK_DT
            await asyncio.sleep(max(0.0, next_t - loop.time()))

    cpu0, wall0 = time.process_time(), time.perf_counter()
    await asyncio.gather(scans(), ticks())
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    return {
        "cpu_share_pct": round(100.0 * cpu / wall, 2),
        "tick_late_ms": {
            "p50": round(_pct(late, 50), 3),
            "p99": round(_pct(late, 99), 3),
            "max": round(max(late), 3),
        },
        "in_loop_pct": round(100.0 * (sum(step_ms) + sum(tick_ms)) / 1e3 / wall, 3),
        "on_step_ms": {"p50": round(_pct(step_ms, 50), 4), "p99": round(_pct(step_ms, 99), 4)},
        "on_tick_ms": {"p50": round(_pct(tick_ms, 50), 4), "p99": round(_pct(tick_ms, 99), 4)},
        "scans": len(step_ms),
        "ticks": len(late),
    }


async def _run(seconds: float, compression: str, rounds: int) -> dict[str, Any]:
    """Alternate off and on phases, so slow drifts of other load hit both alike."""
    with tempfile.TemporaryDirectory() as tmp:
        config = Config.model_validate(
            {"paths": {"data_dir": tmp}, "record": {"compression": compression}}
        )
        recorder = RunRecorder(config, ParamStore(), time.monotonic)
        ranges = _scans(40)
        offs: list[dict[str, Any]] = []
        ons: list[dict[str, Any]] = []
        size = dropped = 0
        for i in range(rounds):
            offs.append(await _phase(recorder, ranges, seconds))
            path = recorder.start(Path(tmp) / f"bench-{i}.mcap")
            ons.append(await _phase(recorder, ranges, seconds))
            dropped += recorder.active.stats.dropped if recorder.active else 0
            recorder.close()
            size += path.stat().st_size

    def mean(rows: list[dict[str, Any]], key: str) -> float:
        return round(statistics.fmean(float(r[key]) for r in rows), 3)

    return {
        "seconds": seconds,
        "rounds": rounds,
        "compression": compression,
        "off": offs,
        "on": ons,
        "cpu_off_pct": mean(offs, "cpu_share_pct"),
        "cpu_on_pct": mean(ons, "cpu_share_pct"),
        "recording_cpu_pct_of_one_core": round(
            mean(ons, "cpu_share_pct") - mean(offs, "cpu_share_pct"), 2
        ),
        "in_loop_pct": mean(ons, "in_loop_pct"),
        "file_mb_per_min": round(size / 1e6 / (seconds * rounds) * 60.0, 2),
        "dropped": dropped,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="per phase")
    parser.add_argument("--compression", choices=["lz4", "zstd", "none"], default="lz4")
    parser.add_argument("--rounds", type=int, default=2, help="off/on pairs")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    result = asyncio.run(_run(args.seconds, args.compression, args.rounds))
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"recording at 40 Hz, {args.compression}, {args.rounds} x {args.seconds:g} s off/on")
    print(f"  CPU, one core:   off {result['cpu_off_pct']:.2f} %  on {result['cpu_on_pct']:.2f} %")
    print(f"  recording costs: {result['recording_cpu_pct_of_one_core']:.2f} % of one core")
    print(
        f"  wall time inside on_step/on_tick: {result['in_loop_pct']:.2f} % "
        "(includes waiting for the CPU and the GIL)"
    )
    for name in ("off", "on"):
        for row in result[name]:
            t = row["tick_late_ms"]
            p50, p99, top = t["p50"], t["p99"], t["max"]
            print(f"  tick lateness {name:>3}: p50 {p50:.3f}  p99 {p99:.3f}  max {top:.3f} ms")
    for row in result["on"]:
        s, k = row["on_step_ms"], row["on_tick_ms"]
        print(
            f"  in the loop: on_step p50 {s['p50']:.4f} / p99 {s['p99']:.4f} ms, "
            f"on_tick p50 {k['p50']:.4f} / p99 {k['p99']:.4f} ms"
        )
    print(f"  file: {result['file_mb_per_min']:.2f} MB/min, dropped {result['dropped']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
