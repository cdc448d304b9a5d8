"""Race-mode lap table (docs/benchmarks.md, "Race mode (issue 22)").

For each track and seed: a ``--driver race`` run in fast mode; the mapping lap, laps 2..N
against the track's raceline limit (``carctl track info --raceline``), the localisation
error against the simulator's truth while racing (p95), the map's wall RMS, and the
per-scan time of the driver by phase (mapping / racing, p99).

    .venv/bin/python bench/race_laps.py --tracks seed Spielberg --seeds 0 1 --laps 10
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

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


def run(name: str, seed: int, laps: int, sets: dict[str, object], mu: float) -> dict[str, object]:
    config = Config()
    track = load_track(track_spec(name))
    world = World(track, config, mu=mu, seed=seed)
    store = ParamStore()
    store.update({"general.driver": "race", "general.dynamic_friction": mu, **sets})
    driver = RaceDriver(config.car, sim=config.sim)
    stack = FastStack(world, config, store, driver=driver)
    origin = np.array(world.lidar_pose())
    session = stack.session(laps, track_name=track.name)
    errors: list[tuple[float, float]] = []
    step_ms: dict[str, list[float]] = {}
    inner = driver.step

    def timed(scan, params, state):  # type: ignore[no-untyped-def]
        t0 = time.perf_counter()
        out = inner(scan, params, state)
        phase = out.debug.get("race", {}).get("phase", "")
        step_ms.setdefault(phase, []).append((time.perf_counter() - t0) * 1e3)
        pose = out.debug.get("race", {}).get("pose")
        if phase == "racing" and pose is not None:
            est = se2.compose(origin, se2.compose(np.array(pose), se2.pose(0.2, 0.0, 0.0)))
            true = np.array(world.lidar_pose())
            errors.append((math.hypot(*(est[:2] - true[:2])), abs(se2.wrap(est[2] - true[2]))))
        return out

    driver.step = timed  # type: ignore[method-assign]
    while not session.done:
        session.step()
    res = stack.finish(session.result())
    limit = raceline_figures(track, mu, config)["raceline_lap_s"]
    race_laps = res.laps[1:]
    e = np.array(errors) if errors else np.zeros((1, 2))
    return {
        "track": track.name,
        "seed": seed,
        "completed": res.completed,
        "crashes": res.crashes,
        "safety_trips": res.safety_trips["count"],
        "ended": res.ended,
        "mapping_lap_s": res.laps[0] if res.laps else None,
        "laps_2_n_avg_s": round(float(np.mean(race_laps)), 3) if race_laps else None,
        "raceline_limit_s": limit,
        "ratio": round(float(np.mean(race_laps)) / float(limit), 3) if race_laps else None,
        "pos_err_p95_m": round(float(np.percentile(e[:, 0], 95)), 4),
        "heading_err_p95_deg": round(math.degrees(float(np.percentile(e[:, 1], 95))), 3),
        "wall_rms_m": round(wall_rms(driver.race_map, track, origin), 4)
        if driver.race_map
        else None,
        "step_p99_ms": {k: round(float(np.percentile(v, 99)), 3) for k, v in step_ms.items()},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--tracks", nargs="+", default=["seed", "Spielberg", "Oschersleben", "Budapest"]
    )
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--laps", type=int, default=10)
    ap.add_argument("--mu", type=float, default=0.9)
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    args = ap.parse_args()
    sets = {k: parse_value(v) for k, _, v in (s.partition("=") for s in args.set)}
    for name in args.tracks:
        for seed in args.seeds:
            print(json.dumps(run(name, seed, args.laps, sets, args.mu)), flush=True)


if __name__ == "__main__":
    main()
