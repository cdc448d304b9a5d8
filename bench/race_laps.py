"""Race-mode lap table (docs/benchmarks.md, "Race mode (issue 22)").

For each track and seed: a ``--driver race`` run in fast mode (the car's core, supervisor
and e-stop included): the mapping lap, laps 2..N against the track's raceline limit
(``carctl track info --raceline``), e-stop trips, the localisation error against the
simulator's truth while racing (p95), the lateral error to the raceline, the map's wall
RMS, the per-scan time of the driver by phase (p99, without the fast simulator's lockstep
waits for background results) and the process's peak memory.

    .venv/bin/python bench/race_laps.py --tracks seed Spielberg --seeds 0 1 --laps 10
    .venv/bin/python bench/race_laps.py --tracks seed --mu 0.6 --driver-mu 0.6
    .venv/bin/python bench/race_laps.py --tracks seed --sim lidar_spurious=0.02 --kidnap 30
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import time
from pathlib import Path
from typing import Any

import numpy as np

from carctl.bench import shared_tracks_dir
from carctl.cli.track import raceline_figures
from carctl.config import Config
from carctl.params import ParamStore, parse_value
from carctl.pipeline.race import se2
from carctl.pipeline.race.driver import RaceDriver
from carctl.sim.track import load_track
from carctl.sim.world import World
from carctl.stack.fast import FastStack
from carctl.stack.mapping import wall_rms


def track_spec(name: str) -> str:
    """``seed`` or a shared track by name (``$CARCTL_TRACKS`` or ``../shared`` beside it)."""
    folder = shared_tracks_dir() or Path("/work/shared/tracks/f1tenth_racetracks")
    return name if name == "seed" else str(folder / f"{name}_centerline.csv")


class Probe:
    """Wraps the driver's step: times it by phase, compares its pose with the truth."""

    def __init__(self, driver: RaceDriver, world: World, origin: np.ndarray) -> None:
        self.driver, self.world, self.origin = driver, world, origin
        self.inner = driver.step
        self.step_ms: dict[str, list[float]] = {}
        self.pairs: list[tuple[np.ndarray, np.ndarray]] = []  # (estimate, truth) LiDAR poses
        self.lateral: list[float] = []
        self.phases: list[tuple[float, str]] = []
        self.remaps = 0
        driver.step = self.step  # type: ignore[method-assign]

    def step(self, scan, params, state):  # type: ignore[no-untyped-def]
        if self.driver.remaps > self.remaps:  # mapping began again: its frame starts here
            self.remaps = self.driver.remaps
            self.origin = np.array(self.world.lidar_pose())
        waited = self.driver.waited
        t0 = time.perf_counter()
        out = self.inner(scan, params, state)
        ms = (time.perf_counter() - t0 - (self.driver.waited - waited)) * 1e3
        race = out.debug.get("race", {})
        phase = race.get("phase", "")
        self.step_ms.setdefault(phase, []).append(ms)
        self.phases.append((self.world.time, phase))
        pose = race.get("pose")
        if phase == "racing" and pose is not None:
            mount = se2.pose(self.world.config.lidar.mount_x, 0.0, 0.0)
            est = se2.compose(self.origin, se2.compose(np.array(pose), mount))
            true = np.array(self.world.lidar_pose())
            self.pairs.append((est, true))
            self.lateral.append(abs(float(race.get("lateral_error", 0.0))))
        return out


def pose_errors(pairs: list[tuple[np.ndarray, np.ndarray]], aligned: bool = False) -> np.ndarray:
    """Position and heading error of each (estimate, truth) pair; ``aligned``: after the
    rigid motion that best lays the estimated path on the true one (the absolute
    trajectory error of SLAM benchmarks). A map is right up to where its frame sits, so a
    frame turned by the start pose's error is not a localisation error."""
    est = np.array([e for e, _ in pairs])
    true = np.array([t for _, t in pairs])
    xy, turn = est[:, :2], 0.0
    if aligned:
        me, mt = xy.mean(axis=0), true[:, :2].mean(axis=0)
        u, _, vt = np.linalg.svd((xy - me).T @ (true[:, :2] - mt))
        d = np.sign(np.linalg.det(vt.T @ u.T))
        rot = vt.T @ np.diag([1.0, d]) @ u.T
        xy = (xy - me) @ rot.T + mt
        turn = math.atan2(rot[1, 0], rot[0, 0])
    heading = np.abs((est[:, 2] + turn - true[:, 2] + math.pi) % (2.0 * math.pi) - math.pi)
    return np.column_stack((np.hypot(*(xy - true[:, :2]).T), heading))


def kidnap(world: World, metres: float) -> None:
    """Move the car ``metres`` on along the track, same speed and heading to the track."""
    s, _ = world.track.progress(world.state.x, world.state.y)
    p, t = world.track.point_at(s + metres)
    vx = world.state.vx
    world.vehicle.reset(float(p[0]), float(p[1]), math.atan2(t[1], t[0]))
    world.vehicle.state.vx = vx


def run(name: str, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    config = Config()
    if args.sim:
        updates = {k: parse_value(v) for k, _, v in (s.partition("=") for s in args.sim)}
        config = config.model_copy(update={"sim": config.sim.model_copy(update=updates)})
    track = load_track(track_spec(name))
    world = World(track, config, mu=args.mu, seed=seed)
    store = ParamStore()
    sets = {k: parse_value(v) for k, _, v in (s.partition("=") for s in args.set)}
    driver_mu = args.mu if args.driver_mu is None else args.driver_mu
    store.update({"general.driver": "race", "general.dynamic_friction": driver_mu, **sets})
    driver = RaceDriver(config.car, sim=config.sim, safety=config.safety)
    stack = FastStack(world, config, store, driver=driver)
    origin = np.array(world.lidar_pose())
    session = stack.session(args.laps, track_name=track.name)
    probe = Probe(driver, world, origin)
    kidnapped: float | None = None
    t0 = time.perf_counter()
    while not session.done:
        session.step()
        if (
            args.kidnap is not None
            and kidnapped is None
            and world.time >= args.kidnap
            and driver.phase.value == "racing"
        ):
            kidnap(world, 2.0)
            kidnapped = world.time
    res = stack.finish(session.result())
    limit = raceline_figures(track, args.mu, config)["raceline_lap_s"]
    race_laps = res.laps[1:]
    e = pose_errors(probe.pairs) if probe.pairs else np.zeros((1, 2))
    out: dict[str, Any] = {
        "track": track.name,
        "seed": seed,
        "completed": res.completed,
        "crashes": res.crashes,
        "crash": res.crash,
        "safety_trips": res.safety_trips["count"],
        "trips_at": [
            (round(t["x"], 1), round(t["y"], 1), round(t["time"], 1))
            for t in res.safety_trips["first"]
        ],
        "ended": res.ended,
        "laps": [round(x, 2) for x in res.laps],
        "mapping_lap_s": res.laps[0] if res.laps else None,
        "laps_2_n_avg_s": round(float(np.mean(race_laps)), 3) if race_laps else None,
        "raceline_limit_s": limit,
        "plan_lap_s": round(driver.raceline.lap_time, 3) if driver.raceline else None,
        "ratio": round(float(np.mean(race_laps)) / float(limit), 3) if race_laps else None,
        "pos_err_p95_m": round(float(np.percentile(e[:, 0], 95)), 4),
        "heading_err_p95_deg": round(math.degrees(float(np.percentile(e[:, 1], 95))), 3),
        **aligned_figures(probe.pairs),
        "lateral_mean_m": round(float(np.mean(probe.lateral)), 4) if probe.lateral else None,
        "lateral_max_m": round(float(np.max(probe.lateral)), 4) if probe.lateral else None,
        "remaps": driver.remaps,
        "odometry_scale": round(driver.odometry_scale, 4),
        "wall_rms_m": round(wall_rms(driver.race_map, track, probe.origin), 4)
        if driver.race_map
        else None,
        "step_p99_ms": {k: round(float(np.percentile(v, 99)), 3) for k, v in probe.step_ms.items()},
        "max_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    if kidnapped is not None:
        lost = [t for t, ph in probe.phases if t >= kidnapped and ph == "lost"]
        out["kidnap_at_s"] = round(kidnapped, 3)
        out["kidnap_detected_after_s"] = round(lost[0] - kidnapped, 3) if lost else None
    return out


def aligned_figures(pairs: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, float]:
    if len(pairs) < 3:
        return {}
    a = pose_errors(pairs, aligned=True)
    return {
        "pos_err_p95_aligned_m": round(float(np.percentile(a[:, 0], 95)), 4),
        "heading_err_p95_aligned_deg": round(math.degrees(float(np.percentile(a[:, 1], 95))), 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--tracks", nargs="+", default=["seed", "Spielberg", "Oschersleben", "Budapest"]
    )
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--laps", type=int, default=10)
    ap.add_argument("--mu", type=float, default=0.9, help="the floor's friction")
    ap.add_argument("--driver-mu", type=float, default=None, help="dynamic_friction (= --mu)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--sim", action="append", default=[], metavar="KEY=VALUE", help="[sim]")
    ap.add_argument("--kidnap", type=float, default=None, metavar="T", help="move 2 m at T s")
    args = ap.parse_args()
    for name in args.tracks:
        for seed in args.seeds:
            print(json.dumps(run(name, seed, args)), flush=True)


if __name__ == "__main__":
    main()
