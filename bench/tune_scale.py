"""How ``carctl tune`` scales with Dask workers, and what a trial costs besides driving.

Every trial runs the same parameter set (the defaults, enqueued N times, no pruning), so
each costs the same simulation and trials per hour compare fairly between 1 and K workers.
Per trial the task records its time inside the simulator (``sim_s``) and its whole time
on the worker (``task_s``: loading the study, sampling, storage writes included); the
overhead is ``task_s - sim_s``. End to end, ``wall * workers / trials - sim_s`` adds the
dispatch and the idle ends (the first and last trials, cluster start excluded).

    .venv/bin/python bench/tune_scale.py                       # 1 then 2 workers, seed track
    .venv/bin/python bench/tune_scale.py --track Spielberg --trials 12 --workers 1,2
"""

from __future__ import annotations

import argparse
import io
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from carctl.cli.tune import find_track
from carctl.config import Config
from carctl.tune import cluster, engine, search
from carctl.tune.objective import RunSpec
from carctl.tune.progress import Progress
from carctl.tune.runs import Scenario
from carctl.tune.space import SpaceRequest, build_space, defaults


def measure(track: str, trials: int, workers: int, laps: int, folder: Path) -> dict[str, Any]:
    t = find_track(track)
    space = tuple(build_space(SpaceRequest("wf5", names=("max_speed",))))
    spec = engine.SearchSpec(
        study=f"scale-{workers}",
        storage=f"sqlite:///{folder / f'scale-{workers}.db'}",
        scenario=Scenario("wf5", Config(), {t.name: t}, {}),
        space=space,
        runs=(RunSpec(t.name, 1, 0.9, laps),),
        prune=False,
    )
    engine.quiet()
    study = engine.open_study(spec, create=True, resume=False, attrs={})
    for _ in range(trials - 1):  # open_study enqueued the first
        study.enqueue_trial(defaults(space), skip_if_exists=False)
    with cluster.connect(workers) as client:
        client.submit(sum, [1]).result()  # workers up before the clock starts
        t0 = time.perf_counter()
        result = search.optimise(client, spec, study, trials, Progress(trials, out=io.StringIO()))
        wall = time.perf_counter() - t0
    recs = [r for r in result.records if r.state is engine.TaskOutcome.COMPLETE]
    sim = statistics.fmean(r.sim_s for r in recs)
    task = statistics.fmean(r.task_s for r in recs)
    return {
        "workers": workers,
        "trials": len(recs),
        "wall_s": round(wall, 2),
        "trials_per_hour": round(len(recs) / wall * 3600.0, 1),
        "sim_s_per_trial": round(sim, 3),
        "task_overhead_pct": round(100.0 * (task - sim) / sim, 2),
        "end_to_end_overhead_pct": round(100.0 * (wall * workers / len(recs) - sim) / sim, 2),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--track", default="seed")
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--laps", type=int, default=1)
    p.add_argument("--workers", default="1,2")
    args = p.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in (int(x) for x in args.workers.split(",")):
            rows.append(measure(args.track, args.trials, k, args.laps, Path(tmp)))
            print(json.dumps(rows[-1]), flush=True)
    base = rows[0]["trials_per_hour"]
    for r in rows[1:]:
        speedup = r["trials_per_hour"] / base
        print(f"{r['workers']} workers: {speedup:.2f}x the trials per hour of {rows[0]['workers']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
