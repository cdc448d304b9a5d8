"""``carctl bench``: pipeline latency per stage, LiDAR ray-casting throughput, fast-mode
closed-loop speed and memory — the numbers in the README's tables."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from carctl.config import Config
from carctl.params import LiveParams, ParamStore
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.registry import DRIVERS, make_driver
from carctl.pipeline.timing import Chain, TimedDriver, interleaved_timings
from carctl.sim.lidar import RayCaster
from carctl.sim.obstacles import Box, parse_obstacles
from carctl.sim.track import Track, load_track
from carctl.sim.world import World
from carctl.stack.fast import FastStack

SHARED_TRACKS = Path(__file__).resolve().parents[2] / "shared" / "tracks" / "f1tenth_racetracks"


def shared_tracks_dir() -> Path | None:
    """The f1tenth tracks beside the checkout (``../shared``), or ``$CARCTL_TRACKS``."""
    env = os.environ.get("CARCTL_TRACKS")
    path = Path(env) if env else SHARED_TRACKS
    return path if path.is_dir() else None


def _bench_tracks() -> list[Track]:
    tracks = [load_track("seed")]
    shared = shared_tracks_dir()
    if shared is not None and (shared / "Spielberg_centerline.csv").exists():
        tracks.append(load_track(shared / "Spielberg_centerline.csv"))
    return tracks


def lidar_throughput(track: Track, n: int) -> float:
    """Scans per second of 1081 beams, cast from poses spread along the centerline."""
    caster = RayCaster(track.wall_segments)
    idx = np.linspace(0, len(track.centerline) - 1, n).astype(int)
    pts = track.centerline[idx]
    nxt = track.centerline[(idx + 5) % len(track.centerline)]
    yaws = np.arctan2(nxt[:, 1] - pts[:, 1], nxt[:, 0] - pts[:, 0])
    t0 = time.perf_counter()
    for (x, y), yaw in zip(pts, yaws, strict=True):
        caster.cast(float(x), float(y), float(yaw))
    return n / (time.perf_counter() - t0)


def sample_scan(config: Config) -> Any:
    """A scan from the seed track at the entry of its first curve: walls, a curve, noise."""
    world = World(load_track("seed"), config, seed=0)
    s, _ = world.track.progress(world.state.x, world.state.y)
    p, t = world.track.point_at(s + 8.0)
    world.vehicle.reset(float(p[0]), float(p[1]), float(np.arctan2(t[1], t[0])))
    return world.scan()


def obstacle_scan(config: Config) -> Any:
    """The start of the seed track with a 0.5 × 0.3 m box 3 m ahead on the centre line:
    the avoidance has a blocked line to plan around, its costly case."""
    track = load_track("seed")
    start = World(track, config, seed=0).state
    s0, _ = track.progress(start.x, start.y)
    p, t = track.point_at(s0 + 3.0)
    box = Box(float(p[0]), float(p[1]), 0.5, 0.3, float(np.arctan2(t[1], t[0])))
    return World(track, config, obstacles=[box], seed=0).scan()


def race_chain(config: Config, params: LiveParams) -> Chain:
    """The race driver localising and tracking on the seed track's map (its true walls),
    standing on its raceline: the per-scan path of a race lap (scan matching in the map,
    pure pursuit)."""
    from carctl.pipeline.race.driver import Phase, RaceDriver
    from carctl.pipeline.race.se2 import compose, inverse, transform
    from carctl.stack.mapping import track_map

    track = load_track("seed")
    world = World(track, config, seed=0)
    origin = np.array(world.lidar_pose())
    driver = RaceDriver(config.car, track_map(track, origin), sim=config.sim)
    driver.lockstep = True
    while driver.raceline is None:  # plans on the map (in the background, on scan time)
        world.time += 0.025
        driver.step(world.scan(), params, VehicleEstimate(0.0))
    line = driver.raceline
    assert line is not None
    k = len(line.path) // 3
    p = transform(origin, line.path[k : k + 2])
    yaw = float(np.arctan2(p[1, 1] - p[0, 1], p[1, 0] - p[0, 0]))
    world.vehicle.reset(float(p[0, 0]), float(p[0, 1]), yaw)
    driver.place(compose(inverse(origin), np.array(world.lidar_pose())))
    scan = world.scan()
    for _ in range(40):  # relocalise, confirm, rejoin the line
        driver.step(scan, params, VehicleEstimate(0.0))
    assert driver.phase is Phase.RACING, driver.phase
    # Timed as on the car: background work (the kidnap watch) runs beside the scan steps
    # instead of the simulator's lockstep waits for it.
    driver.lockstep = False
    return driver, scan, params


def closed_loop(config: Config, driver: str, laps: int) -> dict[str, float]:
    track = load_track("seed")
    world = World(track, config, seed=0)
    store = ParamStore(LiveParams().model_copy())
    store.set("general.driver", driver)
    result = FastStack(world, config, store).run(laps, track_name=track.name)
    return {
        "realtime_factor": result.sim_time_s / result.wall_time_s,
        "sim_time_s": result.sim_time_s,
        "completed": result.completed,
    }


LAP_BOXES = "auto:4:0"
"""The boxes of the lap chain: the obstacle bench's first placement on the seed track."""

LATENCY_STEPS = 10_000
"""Steps per scene chain: 11 s of the costliest chain, long enough that the host's bursts
come in their usual share rather than in one run's luck."""

LATENCY_ROUNDS = 10
"""Turns the scene chains take one after the other (see ``interleaved_timings``)."""

LATENCY_LAPS = 4
"""Laps of the lap chain, about 3,500 scans; its ``p99_rounds`` are those of as many equal
shares of the scans, about a lap each."""


def lap_latency(config: Config, laps: int) -> dict[str, object]:
    """WF5 with obstacle avoidance timed on every scan of ``laps`` closed-loop laps of the
    seed track with ``LAP_BOXES``: the costly moments (a pass planned at speed, the 25
    trial arcs beside a box) in the share a drive has them."""
    track = load_track("seed")
    world = World(track, config, parse_obstacles(LAP_BOXES, track), seed=0)
    store = ParamStore(LiveParams().model_copy())
    store.set("general.driver", "wf5")
    store.set("wall_following.use_obstacle_avoidance", True)
    timed = TimedDriver(make_driver("wf5", config.car))
    result = FastStack(world, config, store, driver=timed).run(laps, track_name=track.name)
    out = timed.summary(laps)
    out["laps"] = result.completed
    out["crashes"] = result.crashes
    return out


_PEAK_RSS_LAUNCHER = """
import os, sys
pid = os.fork()
if pid == 0:
    os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
    os.execv(sys.argv[1], sys.argv[1:])
_, status, usage = os.wait4(pid, 0)
print(usage.ru_maxrss)
sys.exit(os.waitstatus_to_exitcode(status))
"""


def peak_rss_mb(cmd: list[str]) -> float:
    """Peak RSS (MB) of the command ``cmd`` run to its end.

    Linux carries a process's peak RSS across exec, so a child started from this process
    (by vfork or fork) reports this process's peak when that is the higher: the bench's own
    100+ MB, not the run's. A small launcher starts the command and reads its peak from
    ``wait4``; the launcher's few MB are all the command inherits."""
    launch = [sys.executable, "-c", _PEAK_RSS_LAUNCHER, *cmd]
    done = subprocess.run(launch, check=True, capture_output=True, text=True)
    return int(done.stdout.split()[-1]) / 1024.0


def headless_rss_mb(laps: int) -> float:
    """Peak RSS of a whole ``carctl sim --headless`` run in a child process."""
    cmd = [sys.executable, "-m", "carctl", "sim", "--headless", "--laps", str(laps), "--json"]
    return peak_rss_mb(cmd)


def voxel_params(params: LiveParams) -> LiveParams:
    """``params`` with WF5 taking its walls from the recognition chain (``use_voxel``)."""
    wf = params.wall_following.model_copy(update={"use_voxel": True})
    return params.model_copy(update={"wall_following": wf})


def avoid_params(params: LiveParams) -> LiveParams:
    """``params`` with WF5 passing obstacles (``use_obstacle_avoidance``)."""
    wf = params.wall_following.model_copy(update={"use_obstacle_avoidance": True})
    return params.model_copy(update={"wall_following": wf})


def run_benchmarks(quick: bool = False) -> dict[str, Any]:
    config = Config()
    params = LiveParams()
    scan = sample_scan(config)
    n, rounds = (200, 2) if quick else (LATENCY_STEPS, LATENCY_ROUNDS)
    chains: dict[str, Chain] = {
        name: (make_driver(name, config.car), scan, params) for name in DRIVERS
    }
    if "wf5" in DRIVERS:
        chains["wf5_voxel"] = (make_driver("wf5", config.car), scan, voxel_params(params))
        chains["wf5_avoid"] = (
            make_driver("wf5", config.car),
            obstacle_scan(config),
            avoid_params(params),
        )
    if "race" in DRIVERS:
        chains["race"] = race_chain(config, params)
    latency: dict[str, dict[str, object]] = interleaved_timings(chains, n, rounds)
    if "wf5" in DRIVERS:
        latency["wf5_avoid_lap"] = lap_latency(config, 1 if quick else LATENCY_LAPS)
    by_track = {t.name: lidar_throughput(t, 300 if quick else 2000) for t in _bench_tracks()}
    loops = {
        name: closed_loop(config, name, 1 if quick else 3)
        for name in ("disparity", "wf5")
        if name in DRIVERS
    }
    report: dict[str, Any] = {
        "latency_ms": latency,
        "lidar_scans_per_s": min(by_track.values()),
        "lidar_scans_per_s_by_track": by_track,
        "realtime_factor": loops["disparity"]["realtime_factor"],
        "closed_loop": loops,
    }
    if not quick:
        report["headless_10_laps_rss_mb"] = headless_rss_mb(10)
    return report


def format_report(report: dict[str, Any]) -> str:
    lines = ["Pipeline latency (ms)            p50      p99   p99 of each round"]
    for chain, data in report["latency_ms"].items():
        rounds = data.get("p99_rounds", [])
        spread = f"   {min(rounds):.2f}–{max(rounds):.2f} ({len(rounds)})" if rounds else ""
        lines.append(f"  {chain:<28} {data['p50']:7.3f}  {data['p99']:7.3f}{spread}")
        for stage, st in data.get("stages", {}).items():
            lines.append(f"    {stage:<26} {st['p50']:7.3f}  {st['p99']:7.3f}")
    lines.append("LiDAR ray casting (1081 beams)")
    for name, v in report["lidar_scans_per_s_by_track"].items():
        lines.append(f"  {name:<28} {v:9.0f} scans/s")
    lines.append("Fast-mode closed loop (seed track)")
    for name, data in report["closed_loop"].items():
        lines.append(f"  {name:<28} {data['realtime_factor']:7.1f}x real time")
    if "headless_10_laps_rss_mb" in report:
        lines.append(f"Headless 10-lap run peak RSS     {report['headless_10_laps_rss_mb']:.0f} MB")
    return "\n".join(lines)


if __name__ == "__main__":
    print(json.dumps(run_benchmarks(quick="--quick" in sys.argv)))
