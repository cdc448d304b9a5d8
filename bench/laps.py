"""Lap-time scenarios of issue 3, one simulation at a time, printed as a table.

Runs ``carctl sim --headless --json`` as a subprocess when the CLI is installed, else the
same fast-mode simulation in-process (``--inprocess`` forces that). Limits come from the
track's friction-limited speed profile (``carctl track info``) at the same μ.

    .venv/bin/python bench/laps.py                 # every scenario
    .venv/bin/python bench/laps.py --only seed     # seed track, all drivers
    .venv/bin/python bench/laps.py --only tracks   # Spielberg, Oschersleben, Budapest
    .venv/bin/python bench/laps.py --only mu       # friction sweep
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
TRACKS = Path("/work/shared/tracks/f1tenth_racetracks")
CARCTL = ROOT / ".venv" / "bin" / "carctl"


@dataclass
class Run:
    track: str
    driver: str
    laps: int
    seed: int = 0
    mu: float = 0.9
    sets: dict[str, Any] = field(default_factory=dict)

    def label(self) -> str:
        extra = " ".join(f"{k}={v}" for k, v in self.sets.items())
        name = Path(self.track).stem.removesuffix("_centerline")
        return f"{name} {self.driver} s{self.seed} μ{self.mu} {extra}".strip()


def _sets(run: Run) -> dict[str, Any]:
    return {"dynamic_friction": run.mu, **run.sets}


def run_cli(run: Run) -> dict[str, Any]:
    cmd = [
        str(CARCTL),
        "sim",
        "--headless",
        "--json",
        "--laps",
        str(run.laps),
        "--driver",
        run.driver,
        "--seed",
        str(run.seed),
        "--mu",
        str(run.mu),
    ]
    if run.track != "seed":
        cmd += ["--track", run.track]
    for k, v in _sets(run).items():
        cmd += ["--set", f"{k}={json.dumps(v) if isinstance(v, bool) else v}"]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False, cwd=ROOT)
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        raise RuntimeError(f"{' '.join(cmd)} failed: {out.stderr[-500:]}")
    return json.loads(lines[-1])  # type: ignore[no-any-return]


def run_inprocess(run: Run) -> dict[str, Any]:
    from carctl.config import Config
    from carctl.params import LiveParams, ParamStore
    from carctl.sim.track import load_track
    from carctl.sim.world import World
    from carctl.stack.fast import FastStack

    config = Config()
    track = load_track(None if run.track == "seed" else run.track)
    store = ParamStore(LiveParams())
    store.update({"driver": run.driver, **_sets(run)})
    world = World(track, config, mu=run.mu, seed=run.seed)
    result = FastStack(world, config, store).run(run.laps, track_name=track.name)
    return result.to_json()


def limit_lap(track: str, mu: float) -> float:
    from carctl.config import Config
    from carctl.sim.profile import speed_profile
    from carctl.sim.track import load_track

    config = Config()
    t = load_track(None if track == "seed" else track)
    return speed_profile(t, mu, config.car, config.sim).lap_time


def scenarios(only: str | None) -> list[Run]:
    runs: list[Run] = []
    if only in (None, "seed"):
        for driver in ("wf5", "wf2", "disparity"):
            runs += [Run("seed", driver, 10, seed) for seed in range(5)]
    if only in (None, "tracks"):
        for name in ("Spielberg", "Oschersleben", "Budapest"):
            runs.append(Run(str(TRACKS / f"{name}_centerline.csv"), "wf5", 3))
    if only in (None, "mu"):
        runs += [Run("seed", "wf5", 3, 0, mu) for mu in (0.6, 0.8, 1.0)]
        # The driver's μ 15 % too high: does it slow down on sliding rather than crash?
        runs += [
            Run("seed", "wf5", 3, 0, mu, {"dynamic_friction": round(mu * 1.15, 3)})
            for mu in (0.6, 0.8)
        ]
    return runs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=["seed", "tracks", "mu"])
    ap.add_argument("--inprocess", action="store_true")
    ap.add_argument("--json", action="store_true", help="also print every result as JSON")
    args = ap.parse_args(argv)
    use_cli = CARCTL.exists() and not args.inprocess and shutil.which(str(CARCTL)) is not None
    if use_cli and subprocess.run([str(CARCTL), "--help"], capture_output=True).returncode != 0:
        use_cli = False
    header = f"{'scenario':58} {'done':>4} {'crash':>5} {'avg lap':>8} {'limit':>7} {'ratio':>6}"
    print(header)
    print("-" * len(header))
    limits: dict[tuple[str, float], float] = {}
    for run in scenarios(args.only):
        res = run_cli(run) if use_cli else run_inprocess(run)
        key = (run.track, run.mu)
        if key not in limits:
            limits[key] = limit_lap(run.track, run.mu)
        laps = res["laps"]
        avg = statistics.fmean(laps) if laps else float("nan")
        ratio = avg / limits[key] if laps else float("nan")
        print(
            f"{run.label():58} {res['completed']:>4} {res['crashes']:>5} {avg:8.2f} "
            f"{limits[key]:7.2f} {ratio:6.3f}  {res.get('ended', '')}",
            flush=True,
        )
        if args.json:
            print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
