"""Head-to-head figures (issue 23): our car racing simulated opponents in fast mode, with
the supervisor in the loop. One JSON line per run on stdout (with ``--jsonl``) and a
summary table; docs/benchmarks.md "Head-to-head" quotes these.

    .venv/bin/python bench/h2h.py pace --track Spielberg wf5:max_speed=6.5 ...
    .venv/bin/python bench/h2h.py pass --track Spielberg --opponent wf5:max_speed=6.5
    .venv/bin/python bench/h2h.py follow --track Spielberg --opponent SPEC
    .venv/bin/python bench/h2h.py field --track Spielberg --opponent A --opponent B ...
    .venv/bin/python bench/h2h.py tracking --track Spielberg --opponent SPEC
    .venv/bin/python bench/h2h.py speed                   # 2 cars, real-time factor

``pass`` and ``follow`` run ``--placements`` start gaps spread over ``--gaps`` (3-10 m)
for ``--laps`` laps each, seed = placement index (``--only 1 12`` runs just those
placements, the same runs as in the full set); ``field`` runs ``--runs`` seeds with the
opponents ``--start-gap`` apart. ``--workers N`` runs N simulators at once (each run is
deterministic for its seed, so this changes no result).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from carctl.config import Config
from carctl.messages import SpeedLimit
from carctl.params import LiveParams, ParamStore
from carctl.pipeline.racing.behaviour import Mode
from carctl.pipeline.racing.layer import RacingView
from carctl.sim.field import Field, ground_velocity
from carctl.sim.obstacles import parse_obstacles
from carctl.sim.track import Track, load_track
from carctl.stack.batch import RunSpec, WorldFactory
from carctl.stack.field import FieldStack, parse_opponent, plan_grid

ROOT = Path(__file__).resolve().parent.parent
_SHARED = [ROOT.parent / "shared", ROOT.parent.parent / "shared"]  # checkout or worktree
TRACKS = Path(
    os.environ.get("CARCTL_TRACKS")
    or next((str(c) for c in _SHARED if c.exists()), str(_SHARED[0])) + "/tracks/f1tenth_racetracks"
)
_TRACKS: dict[str, Track] = {}


def track_path(name: str) -> str:
    return name if name == "seed" else str(TRACKS / f"{name}_centerline.csv")


def track_of(name: str) -> Track:
    if name not in _TRACKS:
        _TRACKS[name] = load_track(track_path(name))
    return _TRACKS[name]


class Probe:
    """Per control tick: our racing mode, the true gap to the car ahead and, per scan,
    how the tracks compare with the other cars' true states."""

    def __init__(self, stack: FieldStack) -> None:
        self.stack = stack
        self.follow_gaps: list[float] = []  # true time gap while the follow cap binds
        self.modes: dict[str, float] = {}
        self.track_rows: list[tuple[float, float, float, bool]] = []  # err, speed err, age, seen
        self.box_rows: list[tuple[float, float, bool]] = []  # a box's track: speed, age, moving

    def tick(self, field: Field) -> None:
        ego = self.stack.ego
        req = ego.core.request
        view = req.debug.get("racing") if req is not None else None
        if not isinstance(view, RacingView):
            return
        self.modes[view.mode.value] = self.modes.get(view.mode.value, 0.0) + 0.01
        if view.mode is Mode.FOLLOW and req is not None and req.limited_by is SpeedLimit.FOLLOW:
            w = field.worlds[0]
            v = w.state.speed
            gap = self._true_gap(field)
            if v > 1.0 and math.isfinite(gap):
                self.follow_gaps.append(gap / v)

    def _true_gap(self, field: Field) -> float:
        """Along the centre line, our front bumper to the rear of the nearest car ahead."""
        board = field.scoreboard
        d = board.distances()
        ahead = [x - d[0] for x in d[1:] if x > d[0]]
        return min(ahead) - board.car_length if ahead else math.inf

    def scan(self) -> None:
        """The tracks of this scan against the true states of the other cars."""
        ego = self.stack.ego
        layer = ego.core.stepper.racing
        world = self.stack.field.worlds[0]
        s = world.state
        c, si = math.cos(s.yaw), math.sin(s.yaw)
        req = ego.core.request
        view = req.debug.get("racing") if req is not None else None
        if not isinstance(view, RacingView):
            return
        dets = layer.tracker.detections
        for other in self.stack.field.worlds[1:]:
            o = other.state
            dx, dy = o.x - s.x, o.y - s.y
            tx, ty = c * dx + si * dy, -si * dx + c * dy
            if math.hypot(tx, ty) > 12.0:
                continue
            gvx, gvy = ground_velocity(other)
            truth_speed = math.hypot(gvx, gvy)
            near = [t for t in view.tracks if math.hypot(t.x - tx, t.y - ty) < 0.6]
            if not near:
                continue
            t = min(near, key=lambda t: math.hypot(t.x - tx, t.y - ty))
            seen = any(math.hypot(d.x - tx, d.y - ty) < 0.3 for d in dets)
            err = math.hypot(t.x - tx, t.y - ty)
            self.track_rows.append((err, abs(t.speed - truth_speed), t.age, seen))
        for box in world.obstacles:
            dx, dy = box.x - s.x, box.y - s.y
            bx, by = c * dx + si * dy, -si * dx + c * dy
            if not 0.0 < bx < 12.0:
                continue
            near = [t for t in view.tracks if math.hypot(t.x - bx, t.y - by) < 0.6]
            if near:
                t = min(near, key=lambda t: math.hypot(t.x - bx, t.y - by))
                self.box_rows.append((t.speed, t.age, t.moving))


def race(job: dict[str, Any]) -> dict[str, Any]:
    """One run: ``job`` names the track, opponents, start gap, seed, laps, our params."""
    track = track_of(job["track"])
    config = Config()
    store = ParamStore(LiveParams())
    store.update({"racing.enabled": True, **job.get("params", {})}, "bench")
    specs = [parse_opponent(s) for s in job["opponents"]]
    plan = plan_grid(specs, job["gap"], track, config.car.length)
    boxes = parse_obstacles(job.get("obstacles"), track)
    stack = FieldStack(track, config, store, plan, obstacles=boxes, seed=job["seed"])
    probe = Probe(stack)
    if job.get("tracking"):
        orig = stack.ego.pilot.on_scan

        def on_scan(world: Any) -> None:
            orig(world)
            probe.scan()

        stack.ego.pilot.on_scan = on_scan  # type: ignore[method-assign]
    cpu0, wall0 = time.process_time(), time.perf_counter()
    result = stack.run(job["laps"], track_name=track.name, observer=probe.tick)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    out = result.to_json()
    out["job"] = job
    out["cpu_s"] = round(cpu, 2)
    out["wall_s"] = round(wall, 2)
    out["follow_time_gaps"] = {
        "n": len(probe.follow_gaps),
        "mean": round(statistics.fmean(probe.follow_gaps), 3) if probe.follow_gaps else None,
    }
    out["modes_s"] = {k: round(v, 2) for k, v in probe.modes.items()}
    if job.get("tracking"):
        out["tracking"] = tracking_stats(probe.track_rows)
        out["tracking"]["boxes"] = box_stats(probe.box_rows)
    return out


def tracking_stats(rows: list[tuple[float, float, float, bool]]) -> dict[str, Any]:
    """Tracks 0.5 s or more after first sight, while the car is seen, and while it is
    hidden (coasting)."""
    out: dict[str, Any] = {}
    for name, want in (("seen", True), ("coasting", False)):
        sel = [(e, v) for e, v, age, seen in rows if age >= 0.5 and seen == want]
        if not sel:
            out[name] = {"n": 0}
            continue
        e = np.array([x[0] for x in sel])
        v = np.array([x[1] for x in sel])
        out[name] = {
            "n": len(sel),
            "position_rms_m": round(float(np.sqrt((e**2).mean())), 4),
            "speed_err_mean": round(float(v.mean()), 3),
            "speed_err_rms": round(float(np.sqrt((v**2).mean())), 3),
            "speed_err_p95": round(float(np.percentile(v, 95)), 3),
        }
    return out


def box_stats(rows: list[tuple[float, float, bool]]) -> dict[str, Any]:
    """The speed the tracks of static boxes read, 0.5 s or more after first sight."""
    speeds = np.array([v for v, age, _ in rows if age >= 0.5])
    if speeds.size == 0:
        return {"n": 0}
    return {
        "n": int(speeds.size),
        "speed_mean": round(float(speeds.mean()), 3),
        "speed_p95": round(float(np.percentile(speeds, 95)), 3),
        "speed_max": round(float(speeds.max()), 3),
        "moving_share": round(sum(1 for _, age, m in rows if age >= 0.5 and m) / speeds.size, 4),
    }


def first_pass(r: dict[str, Any]) -> dict[str, Any] | None:
    for p in r["field"]["passes"]:
        if p["passer"] == "ego":
            return dict(p)
    return None


def run_jobs(jobs: list[dict[str, Any]], workers: int, jsonl: bool) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    if workers <= 1:
        results = map(race, jobs)
    else:
        pool = ProcessPoolExecutor(max_workers=workers)
        results = pool.map(race, jobs)
    for r in results:
        out.append(r)
        if jsonl:
            print(json.dumps(r), flush=True)
        else:
            print(row(r), file=sys.stderr, flush=True)
    return out


def row(r: dict[str, Any]) -> str:
    f = r["field"]
    fp = first_pass(r)
    where = f"lap {fp['lap']} s={fp['s']:.0f} m at {fp['time']:.1f} s" if fp else "none"
    gaps = r["follow_time_gaps"]["mean"]
    return (
        f"gap {r['job']['gap']:5.2f} seed {r['job']['seed']:2d}: laps {r['completed']} "
        f"{r['ended']:>8}, contacts {f['totals']['contacts']}, trips "
        f"{r['safety_trips']['count']}, "
        f"passes {sum(1 for p in f['passes'] if p['passer'] == 'ego')}"
        f" (first {where}), min gap {f['totals']['min_gap_m']} m, follow tau {gaps}, "
        f"{r['sim_time_s'] / max(r['wall_s'], 1e-9):.1f}x real time"
    )


def placements(args: argparse.Namespace) -> list[tuple[float, int]]:
    lo, hi = args.gaps
    n = args.placements
    gaps = np.linspace(lo, hi, n) if n > 1 else np.array([lo])
    out = [(round(float(g), 2), k + args.first_seed) for k, g in enumerate(gaps)]
    return [x for k, x in enumerate(out) if not args.only or k in args.only]


def summary(kind: str, args: argparse.Namespace, rs: list[dict[str, Any]]) -> None:
    n = len(rs)
    contacts = sum(r["field"]["totals"]["contacts"] for r in rs)
    trips = sum(r["safety_trips"]["count"] for r in rs)
    crashes = sum(r["crashes"] for r in rs)
    passed2 = sum(1 for r in rs if (fp := first_pass(r)) is not None and fp["lap"] <= 2)
    passed = sum(1 for r in rs if first_pass(r) is not None)
    taus = [r["follow_time_gaps"]["mean"] for r in rs if r["follow_time_gaps"]["mean"]]
    sim = sum(r["sim_time_s"] for r in rs)
    wall = sum(r["wall_s"] for r in rs)
    cpu = sum(r["cpu_s"] for r in rs)
    print(f"## {kind}: {args.track}, opponents {args.opponent}, {n} runs x {args.laps} laps")
    print(f"- runs completing a pass within two laps: {passed2}/{n} ({100 * passed2 / n:.0f} %)")
    print(f"- runs with any pass: {passed}/{n}")
    print(f"- contacts: {contacts}; our crashes: {crashes}; our safety trips: {trips}")
    if taus:
        print(
            f"- true time gap while the follow cap binds: mean of run means "
            f"{statistics.fmean(taus):.3f} s (set {args.time_gap}), "
            f"runs {min(taus):.3f}-{max(taus):.3f}"
        )
    print(
        f"- simulated {sim:.0f} s in {wall:.0f} s wall ({sim / wall:.1f}x), {cpu:.0f} s CPU "
        f"({sim / cpu:.1f}x per CPU s)"
    )
    where = [first_pass(r) for r in rs]
    print(
        "- first passes: "
        + ", ".join(f"lap {p['lap']} s={p['s']:.0f}" if p else "none" for p in where)
    )


def pace(args: argparse.Namespace) -> None:
    """Each spec alone on the track: its lap against ours."""
    factory = WorldFactory()
    base = factory.run(RunSpec(track=track_path(args.track), laps=args.laps))
    ours = statistics.fmean(base.laps)
    print(f"{args.track}: our WF5 {ours:.2f} s per lap ({base.laps})")
    for text in args.specs:
        spec = parse_opponent(text)
        r = factory.run(
            RunSpec(
                track=track_path(args.track),
                laps=args.laps,
                driver=spec.driver,
                params=dict(spec.params),
            )
        )
        lap = statistics.fmean(r.laps) if r.laps else math.nan
        print(
            f"  {text}: {lap:.2f} s, {ours / lap * 100:.1f} % of our pace, {r.ended}, "
            f"trips {r.safety_trips['count']}"
        )


def speed(args: argparse.Namespace) -> None:
    """Two cars in fast mode: simulated seconds per wall and per CPU second."""
    job = {
        "track": args.track,
        "opponents": args.opponent or ["wf5:max_speed=6.5"],
        "gap": 5.0,
        "seed": 0,
        "laps": args.laps,
    }
    r = race(job)
    print(
        f"{args.track}, 2 cars, {args.laps} laps: {r['sim_time_s']} s simulated in "
        f"{r['wall_s']} s wall ({r['sim_time_s'] / r['wall_s']:.1f}x real time), "
        f"{r['cpu_s']} s CPU ({r['sim_time_s'] / r['cpu_s']:.1f}x per CPU s)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("kind", choices=["pace", "pass", "follow", "field", "tracking", "speed"])
    ap.add_argument("specs", nargs="*", help="pace: opponent specs to time alone")
    ap.add_argument("--track", default="Spielberg")
    ap.add_argument("--opponent", action="append", default=[])
    ap.add_argument("--laps", type=int, default=5)
    ap.add_argument("--placements", type=int, default=20)
    ap.add_argument("--gaps", type=float, nargs=2, default=(3.0, 10.0))
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument(
        "--only", type=int, nargs="+", default=[], help="pass/follow: these placement indices"
    )
    ap.add_argument("--runs", type=int, default=10, help="field: runs (seeds)")
    ap.add_argument("--start-gap", type=float, default=6.0, help="field: m between cars")
    ap.add_argument("--set", action="append", default=[], help="our NAME=VALUE")
    ap.add_argument("--obstacles", default=None, help="static boxes, e.g. auto:12:0")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--jsonl", action="store_true")
    args = ap.parse_args()
    params: dict[str, Any] = {}
    for item in args.set:
        k, _, v = item.partition("=")
        params[k] = json.loads(v) if v not in ("true", "false") else v == "true"
    args.time_gap = params.get("time_gap", LiveParams().racing.time_gap)
    if args.kind == "pace":
        pace(args)
        return
    if args.kind == "speed":
        speed(args)
        return
    if args.kind == "field":
        jobs = [
            {
                "track": args.track,
                "opponents": args.opponent,
                "gap": args.start_gap,
                "seed": args.first_seed + k,
                "laps": args.laps,
                "params": params,
            }
            for k in range(args.runs)
        ]
    else:
        jobs = [
            {
                "track": args.track,
                "opponents": args.opponent,
                "gap": g,
                "seed": s,
                "laps": args.laps,
                "params": params,
                "tracking": args.kind == "tracking",
                "obstacles": args.obstacles,
            }
            for g, s in placements(args)
        ]
    rs = run_jobs(jobs, args.workers, args.jsonl)
    summary(args.kind, args, rs)
    if args.kind == "tracking":
        rows = [r["tracking"] for r in rs]
        for key in ("seen", "coasting"):
            n = sum(x[key]["n"] for x in rows)
            if n:
                pos = math.sqrt(
                    sum(x[key]["position_rms_m"] ** 2 * x[key]["n"] for x in rows if x[key]["n"])
                    / n
                )
                sp = math.sqrt(
                    sum(x[key]["speed_err_rms"] ** 2 * x[key]["n"] for x in rows if x[key]["n"]) / n
                )
                print(
                    f"- tracking, {key}: {n} samples, position RMS {pos:.3f} m, "
                    f"speed error RMS {sp:.3f} m/s, worst run p95 "
                    f"{max(x[key].get('speed_err_p95', 0.0) for x in rows):.3f} m/s"
                )
        boxes = [x["boxes"] for x in rows if x["boxes"]["n"]]
        if boxes:
            n = sum(b["n"] for b in boxes)
            mean = sum(b["speed_mean"] * b["n"] for b in boxes) / n
            print(
                f"- static boxes: {n} samples, speed mean {mean:.3f} m/s, worst run p95 "
                f"{max(b['speed_p95'] for b in boxes):.3f}, "
                f"max {max(b['speed_max'] for b in boxes):.3f} m/s, flagged moving "
                f"{max(b['moving_share'] for b in boxes) * 100:.1f} % at worst"
            )


if __name__ == "__main__":
    main()
