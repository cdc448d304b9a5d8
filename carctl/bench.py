"""``carctl bench``: pipeline latency per stage, LiDAR ray-casting throughput, fast-mode
closed-loop speed and memory — the numbers in the README's tables."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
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

CHECKOUT = Path(__file__).resolve().parents[1]
TRACKS_IN_SHARED = Path("shared") / "tracks" / "f1tenth_racetracks"
SHARED_TRACKS = CHECKOUT.parent / TRACKS_IN_SHARED


def shared_tracks_candidates(checkout: Path = CHECKOUT) -> list[Path]:
    """Where the f1tenth tracks (GPL-3.0, never shipped) are looked for: ``$CARCTL_TRACKS``
    alone when set; else ``../shared`` beside the checkout and, when it is a git worktree,
    beside its main checkout (whose ``.git`` the worktree's ``.git`` file points into)."""
    env = os.environ.get("CARCTL_TRACKS")
    if env:
        return [Path(env)]
    found = [checkout.parent / TRACKS_IN_SHARED]
    git = checkout / ".git"
    if git.is_file():  # "gitdir: <main checkout>/.git/worktrees/<name>"
        text = git.read_text(encoding="utf-8", errors="replace").strip()
        if text.startswith("gitdir:"):
            main = Path(text.removeprefix("gitdir:").strip()).parents[2]
            found.append(main.parent / TRACKS_IN_SHARED)
    return found


def shared_tracks_dir() -> Path | None:
    """The f1tenth tracks folder, or None (see :func:`shared_tracks_candidates`)."""
    return next((path for path in shared_tracks_candidates() if path.is_dir()), None)


def _bench_tracks() -> list[Track]:
    tracks = [load_track("seed")]
    shared = shared_tracks_dir()
    if shared is not None and (shared / "Spielberg_centerline.csv").exists():
        tracks.append(load_track(shared / "Spielberg_centerline.csv"))
    return tracks


def split_segments(segments: np.ndarray, parts: int) -> np.ndarray:
    """Each segment cut into ``parts`` collinear pieces: the same walls in ``parts`` times
    as many segments, for the question whether ray casting's cost grows with their count."""
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    f = np.arange(parts + 1) / parts
    a, b = seg[:, None, :2], seg[:, None, 2:]
    pts = a + (b - a) * f[None, :, None]
    return np.concatenate((pts[:, :-1], pts[:, 1:]), axis=2).reshape(-1, 4)


def lidar_throughput(track: Track, n: int, segments: np.ndarray | None = None) -> float:
    """Scans per second of 1081 beams, cast from poses spread along the centerline
    (against ``segments``, the track's walls by default)."""
    caster = RayCaster(track.wall_segments if segments is None else segments)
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


def _stack(config: Config, track: Track, driver: str, seed: int = 0) -> FastStack:
    """The car's fast-mode stack, supervisor included (every figure here has it)."""
    world = World(track, config, seed=seed)
    store = ParamStore(LiveParams().model_copy())
    store.set("general.driver", driver)
    return FastStack(world, config, store)


def closed_loop(
    config: Config, driver: str, laps: int, track: Track | None = None
) -> dict[str, float]:
    """Fast mode's real-time factor: simulated seconds per wall-clock second of stepping
    (the world is built before the clock starts; see ``trial_startup_s`` for that)."""
    track = track or load_track("seed")
    stack = _stack(config, track, driver)
    cpu0 = time.process_time()
    result = stack.run(laps, track_name=track.name)
    cpu = time.process_time() - cpu0
    return {
        "realtime_factor": result.sim_time_s / result.wall_time_s,
        # Simulated seconds per second of this process's CPU time: what the factor would
        # be with the CPU to itself (a shared machine's other jobs lower the wall one).
        "cpu_factor": result.sim_time_s / max(cpu, 1e-9),
        "sim_time_s": result.sim_time_s,
        "wall_time_s": result.wall_time_s,
        "completed": result.completed,
    }


class _Stopwatches:
    """Wall time spent in named callables, by replacing them on their objects with timed
    wrappers (a wrapper costs ~0.2 µs a call; nested ones are subtracted by the caller)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}

    def wrap(self, owner: object, attr: str, label: str) -> None:
        inner = getattr(owner, attr)
        clock = time.perf_counter
        seconds, calls = self.seconds, self.calls
        seconds.setdefault(label, 0.0)
        calls.setdefault(label, 0)

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = clock()
            try:
                return inner(*args, **kwargs)
            finally:
                seconds[label] += clock() - t0
                calls[label] += 1

        setattr(owner, attr, timed)


SIM_COMPONENTS = (
    "driver",
    "supervisor",
    "lidar",
    "vehicle",
    "collision",
    "laptimer",
    "control",
    "referee",
)
"""The shares ``component_profile`` reports; "other" is the rest of the session's step."""


def component_profile(
    config: Config, driver: str, laps: int, track: Track | None = None
) -> dict[str, Any]:
    """Where a fast-mode run's wall time goes, per component: share of the stepping time
    and milliseconds per simulated second. Timed with wrappers around each component's
    entry point on this world (driver step, scan, vehicle sub-steps, collision check, lap
    timer, the supervisor's and the control step's parts of a tick, referee), so the
    figures add up to the run."""
    from carctl.sim.runner import run_session

    track = track or load_track("seed")
    stack = _stack(config, track, driver)
    world, core = stack.world, stack.core
    session = stack.session(laps, track_name=track.name)
    watch = _Stopwatches()
    watch.wrap(core.stepper.driver, "step", "driver")
    watch.wrap(core.supervisor, "step", "supervisor")
    watch.wrap(world, "scan", "lidar")
    watch.wrap(world.vehicle, "advance", "vehicle")
    watch.wrap(world, "collides", "collision")
    watch.wrap(world.timer, "update", "laptimer")
    watch.wrap(core.controller, "tick", "control")
    watch.wrap(session.referee, "check", "referee")
    t0 = time.perf_counter()
    result = run_session(session)
    total = time.perf_counter() - t0
    sim_s = max(result.sim_time_s, 1e-9)
    parts = {k: watch.seconds.get(k, 0.0) for k in SIM_COMPONENTS}
    parts["other"] = max(0.0, total - sum(parts.values()))
    return {
        "wall_time_s": total,
        "sim_time_s": result.sim_time_s,
        "share": {k: v / total for k, v in parts.items()},
        "ms_per_sim_s": {k: 1e3 * v / sim_s for k, v in parts.items()},
        "calls": dict(watch.calls),
    }


def supervisor_tick_cost(config: Config, laps: int, track: Track | None = None) -> dict[str, float]:
    """Cost of the safety supervisor at every control tick of a WF5 fast-mode run, as the
    car's core steps it (newest scan and request, commanded speed and steering, the VESC
    state; emergency stop on, autodrive holding the dead-man). Microseconds per tick, of
    which the emergency stop's, and ms per simulated second."""
    from carctl.sim.runner import run_session

    safety = config.safety.model_copy(update={"emergency_stop": True})
    config = config.model_copy(update={"safety": safety})
    track = track or load_track("seed")
    stack = _stack(config, track, "wf5")
    watch = _Stopwatches()
    watch.wrap(stack.core.supervisor, "step", "supervisor")
    watch.wrap(stack.core.supervisor.estop, "update", "estop")
    result = run_session(stack.session(laps, track_name=track.name))
    n = max(watch.calls["supervisor"], 1)
    return {
        "us_per_tick": 1e6 * watch.seconds["supervisor"] / n,
        "estop_us_per_tick": 1e6 * watch.seconds["estop"] / n,
        "ms_per_sim_s": 1e3 * watch.seconds["supervisor"] / max(result.sim_time_s, 1e-9),
    }


def scaled_track(path: Path, factor: float) -> Track:
    """A centerline track with its layout scaled by ``factor`` and its widths kept: a
    track ``factor`` times as long with ``factor`` times the wall segments' span, for the
    question whether ray casting's cost grows with the track."""
    from carctl.sim.track import track_from_csv_text

    rows = []
    for line in path.read_text(encoding="utf-8").splitlines():
        parts = [p.strip() for p in line.split(",")]
        if not line.strip() or line.lstrip().startswith("#") or len(parts) < 4:
            continue
        x, y, wr, wl = (float(p) for p in parts[:4])
        rows.append(f"{x * factor},{y * factor},{wr},{wl}")
    name = f"{path.stem.removesuffix('_centerline')}x{factor:g}"
    return track_from_csv_text("\n".join(rows), f"{path} scaled {factor:g}", name)


def trial_startup_s(track: str | Path, driver: str, trials: int) -> dict[str, float]:
    """Seconds from a trial's spec to its first simulated step in a warm tuning worker
    (imports done, one :class:`~carctl.sim.batch.WorldFactory` for all trials): the
    world, driver, pilot and session. ``first_s`` includes loading the track and
    compiling what the process compiles once; ``median_s`` is what each later trial pays.
    """
    from carctl.stack.batch import RunSpec, WorldFactory

    factory = WorldFactory()
    times = []
    for k in range(trials):
        t0 = time.perf_counter()
        session = factory.session(RunSpec(track=track, driver=driver, seed=k))
        session.step()
        times.append(time.perf_counter() - t0)
    later = times[1:] or times
    return {"first_s": times[0], "median_s": float(np.median(later)), "max_s": max(later)}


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


RACING_OPPONENT = "wf5:max_speed=4"
"""The racing chain's opponent on the seed track: about 70 % of our pace (docs/benchmarks.md)."""


class _GuidedStopwatch:
    """WF5 with its ``plan`` and ``drive`` timed, so that what the racing layer's step
    spends besides them (tracking, behaviour, the view) is the rest of it."""

    def __init__(self, driver: Any, clock: Callable[[], float] = time.perf_counter) -> None:
        self.driver = driver
        self.name = driver.name
        self.spent = 0.0
        self._clock = clock

    def reset(self) -> None:
        self.driver.reset()

    def _timed(self, call: Any, *args: Any) -> Any:
        t0 = self._clock()
        try:
            return call(*args)
        finally:
            self.spent += self._clock() - t0

    def step(self, scan: Any, params: LiveParams, state: VehicleEstimate) -> Any:
        return self._timed(self.driver.step, scan, params, state)

    def plan(self, scan: Any, params: LiveParams, state: VehicleEstimate) -> Any:
        return self._timed(self.driver.plan, scan, params, state)

    def drive(self, guidance: Any) -> Any:
        return self._timed(self.driver.drive, guidance)


def racing_lap_latency(
    config: Config, laps: int, clock: Callable[[], float] = time.perf_counter
) -> dict[str, object]:
    """WF5 with the racing layer behind ``RACING_OPPONENT`` on the seed track, timed on
    every scan of ``laps`` laps: the layer's whole step, and what it adds to WF5's own
    plan and drive (tracking with the scan match, behaviour, the HUD's view). On a loaded
    host ``clock=time.thread_time`` (CPU time of this thread) leaves out the preemptions."""
    from carctl.stack.field import FieldStack, parse_opponent, plan_grid

    track = load_track("seed")
    store = ParamStore(LiveParams().model_copy())
    store.set("racing.enabled", True)
    plan = plan_grid([parse_opponent(RACING_OPPONENT)], 5.0, track, config.car.length)
    wf5 = _GuidedStopwatch(make_driver("wf5", config.car), clock)
    field = FieldStack(track, config, store, plan, driver=wf5, seed=0)
    layer = field.ego.core.stepper.racing
    inner = layer.step
    totals: list[float] = []
    added: list[float] = []

    def timed(*args: Any) -> Any:
        before = wf5.spent
        t0 = clock()
        request = inner(*args)
        total = clock() - t0
        totals.append(total)
        added.append(total - (wf5.spent - before))
        return request

    layer.step = timed  # type: ignore[method-assign,assignment]
    result = field.run(laps, track_name=track.name)
    whole, extra = np.asarray(totals) * 1e3, np.asarray(added) * 1e3
    return {
        "p50": float(np.percentile(whole, 50)),
        "p99": float(np.percentile(whole, 99)),
        "added_p50": float(np.percentile(extra, 50)),
        "added_p99": float(np.percentile(extra, 99)),
        "n": len(totals),
        "laps": result.completed,
        "crashes": result.crashes,
    }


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
        latency["wf5_racing_lap"] = racing_lap_latency(config, 1 if quick else LATENCY_LAPS)
    by_track = {t.name: lidar_throughput(t, 300 if quick else 2000) for t in _bench_tracks()}
    loops = {
        name: closed_loop(config, name, 1 if quick else 3)
        for name in ("disparity", "wf5", "wf2")
        if name in DRIVERS
    }
    shares = component_profile(config, "wf5", 1, load_track("seed"))["share"]
    supervisor = supervisor_tick_cost(config, 1)
    report: dict[str, Any] = {
        "latency_ms": latency,
        "lidar_scans_per_s": min(by_track.values()),
        "lidar_scans_per_s_by_track": by_track,
        "realtime_factor": loops["disparity"]["realtime_factor"],
        "closed_loop": loops,
        "component_share": shares,
        "supervisor_tick": supervisor,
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
        if "added_p99" in data:
            added = f"{data['added_p50']:7.3f}  {data['added_p99']:7.3f}"
            lines.append(f"    {'added by the racing layer':<26} {added}")
    lines.append("LiDAR ray casting (1081 beams)")
    for name, v in report["lidar_scans_per_s_by_track"].items():
        lines.append(f"  {name:<28} {v:9.0f} scans/s")
    lines.append("Fast-mode closed loop (seed track)")
    for name, data in report["closed_loop"].items():
        cpu = f"  ({data['cpu_factor']:.1f}x per CPU second)" if "cpu_factor" in data else ""
        lines.append(f"  {name:<28} {data['realtime_factor']:7.1f}x real time{cpu}")
    if "component_share" in report:
        lines.append("Fast-mode time by component (WF5, seed track, one lap)")
        for comp, share in sorted(report["component_share"].items(), key=lambda kv: -kv[1]):
            lines.append(f"  {comp:<28} {100 * share:7.1f} %")
    if "supervisor_tick" in report:
        sup = report["supervisor_tick"]
        lines.append(
            f"Supervisor.step per control tick (WF5 run): {sup['us_per_tick']:.1f} us, emergency"
            f" stop {sup['estop_us_per_tick']:.1f} us ({sup['ms_per_sim_s']:.2f} ms per sim s)"
        )
    if "headless_10_laps_rss_mb" in report:
        lines.append(f"Headless 10-lap run peak RSS     {report['headless_10_laps_rss_mb']:.0f} MB")
    return "\n".join(lines)


if __name__ == "__main__":
    print(json.dumps(run_benchmarks(quick="--quick" in sys.argv)))
