"""A tuned parameter file against the defaults on tracks, μ and seeds of your choice, on
Dask workers: mean lap per track and μ, crashes and e-stop trips, the ratio to the defaults.

    .venv/bin/python bench/tune_check.py wf5-speed.json --tracks Budapest,seed \\
        --seeds 101,102,103 --laps 10 --mu 0.9
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

from carctl.cli.common import params_file_changes
from carctl.cli.tune import find_track
from carctl.config import Config
from carctl.tune import cluster, search
from carctl.tune.objective import RunSpec
from carctl.tune.runs import Scenario


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("params", type=Path)
    p.add_argument("--driver", default="wf5")
    p.add_argument("--tracks", default="seed")
    p.add_argument("--seeds", default="101,102,103")
    p.add_argument("--mu", default="0.9")
    p.add_argument("--laps", type=int, default=10)
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()
    tracks = {t.name: t for t in (find_track(s) for s in args.tracks.split(","))}
    seeds = [int(s) for s in args.seeds.split(",")]
    mus = [float(m) for m in args.mu.split(",")]
    runs = [RunSpec(t, s, mu, args.laps) for t in tracks for mu in mus for s in seeds]
    changes = params_file_changes(args.params)
    changes.pop("general.driver", None)
    cands = [
        search.Candidate("tuned", 0, changes),
        search.Candidate("defaults", None, {}),
    ]
    scenario = Scenario(args.driver, Config(), tracks, {})
    with cluster.connect(args.workers) as client:
        search.validate(client, scenario, cands, runs, lambda s: print(s, file=sys.stderr))
    laps: dict[tuple[str, str, float], list[float]] = defaultdict(list)
    bad: dict[tuple[str, str, float], int] = defaultdict(int)
    for c in cands:
        for o in c.outcomes:
            laps[(c.label, o.track, o.mu)] += o.laps
            bad[(c.label, o.track, o.mu)] += int(not o.clean)
    print(
        f"{'track':14} {'mu':>4} {'defaults s':>11} {'tuned s':>9} {'tuned/def':>9} "
        f"{'failed runs (def/tuned)':>24}"
    )
    for t in tracks:
        for mu in mus:
            d, u = laps[("defaults", t, mu)], laps[("tuned", t, mu)]
            md = sum(d) / len(d) if d else float("nan")
            mt = sum(u) / len(u) if u else float("nan")
            fails = f"{bad[('defaults', t, mu)]}/{bad[('tuned', t, mu)]} of {len(seeds)}"
            print(f"{t:14} {mu:4.2f} {md:11.3f} {mt:9.3f} {mt / md:9.3f} {fails:>24}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
