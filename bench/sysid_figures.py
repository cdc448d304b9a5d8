"""Issue 26's identification figures: a simulated car with constants drawn at random within
±30 % of the defaults drives the calibration script (``carctl sim --calibrate``), ``carctl
sysid`` fits it starting from the defaults, and the fit is judged against the truth and on
a held-out lap (WF5 on the seed track) the true car drove:

* each constant's error (μ and the rear's μ absolute, the steering offset in rad, the rest
  relative), and whether it lies within its bound (μ 0.03, the others 5 %);
* the held-out lap cut into 1.5 s segments, each replayed open-loop by the fitted model
  from the state its first scans show: speed and path RMS against the scan-matched motion;
* the held-out lap driven again, closed loop, in a simulator configured with the fit (and,
  for comparison, with the defaults): speed and path RMS against the true car's lap at the
  same place on the track.

    .venv/bin/python bench/sysid_figures.py --draws 3 --seed 7
    .venv/bin/python bench/sysid_figures.py --draws 3 --seed 7 --noise 0.02 --dropout 0.05

One process, one simulation at a time; a draw takes 2-4 minutes (the fit is most of it).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from carctl.config import Config
from carctl.params import LiveParams, ParamStore
from carctl.pipeline.race import se2
from carctl.sim.track import load_track
from carctl.sim.world import World
from carctl.stack.calibrate_sim import simulate_calibration
from carctl.stack.fast import FastOptions, FastStack
from carctl.sysid.data import load_drive
from carctl.sysid.evaluate import replay, summary
from carctl.sysid.fit import FitOptions
from carctl.sysid.model import PARAMS, configs, current_values, rollout
from carctl.sysid.motion import Segment, cut_segments, track_motion
from carctl.sysid.session import SysidOptions, identify

SPREAD = 0.3  # ±30 % of the default
TRIM = 0.05  # rad: the steering offset is drawn within ±this (its default is 0)
MU_BOUND = 0.03
REL_BOUND = 0.05
TRIM_BOUND = 0.005  # rad


def draw(rng: np.random.Generator, base: Config) -> dict[str, float]:
    """True constants: each within ±30 % of its default; the servo centre a steering offset
    within ±TRIM rad; the delay kept above one physics step."""
    values = current_values(base.car, base.sim)
    out = {}
    for p in PARAMS:
        if p.name == "servo_center":
            offset = rng.uniform(-TRIM, TRIM)
            out[p.name] = values[p.name] + base.car.servo_gain * offset
        else:
            out[p.name] = values[p.name] * rng.uniform(1.0 - SPREAD, 1.0 + SPREAD)
    return out


def true_config(base: Config, truth: dict[str, float], noise: float, dropout: float) -> Config:
    """The simulated car that really has ``truth``; its carctl still believes ``base.car``
    (the ERPM gain and servo centre go to [sim.plant])."""
    _, sim = configs(base.car, base.sim, truth)
    plant = sim.plant.model_copy(
        update={
            "speed_to_erpm_gain": truth["speed_to_erpm_gain"],
            "servo_center": truth["servo_center"],
        }
    )
    sim = sim.model_copy(update={"plant": plant, "lidar_noise": noise, "lidar_dropout": dropout})
    return base.model_copy(update={"sim": sim})


def fitted_config(base: Config, values: dict[str, float], noise: float, dropout: float) -> Config:
    return true_config(base, values, noise, dropout)


def errors(truth: dict[str, float], got: dict[str, float], base: Config) -> dict[str, float]:
    """Per constant: absolute for μ (front, rear), rad for the steering offset, else relative."""
    out = {}
    for p in PARAMS:
        t, g = truth[p.name], got[p.name]
        if p.name == "mu":
            out[p.name] = g - t
        elif p.name == "servo_center":
            out[p.name] = (g - t) / base.car.servo_gain
        else:
            out[p.name] = (g - t) / t
    out["rear_mu"] = got["mu"] * got["rear_grip"] - truth["mu"] * truth["rear_grip"]
    return out


def within(name: str, err: float, scale: float) -> bool:
    if name in ("mu", "rear_mu"):
        return abs(err) <= MU_BOUND * scale
    if name == "servo_center":
        return abs(err) <= TRIM_BOUND * scale
    return abs(err) <= REL_BOUND * scale


@dataclass
class Trace:
    xy: np.ndarray
    speed: np.ndarray
    lap: float | None
    crashed: bool
    t: np.ndarray  # the true state at every step: time, x, y, yaw, vx, vy, yaw rate
    state: np.ndarray


def drive_lap(config: Config, seed: int, record: Path | None) -> Trace:
    """WF5 one lap on the seed track; the true path and speed every control tick."""
    track = load_track("seed")
    world = World(track, config, seed=seed)
    store = ParamStore(LiveParams())
    store.update({"general.driver": "wf5"}, "bench")
    stack = FastStack(world, config, store, options=FastOptions(record=record))
    session = stack.session(1, track_name=track.name)
    xy, speed, t, state = [], [], [], []
    try:
        while not session.done:
            session.step()
            s = world.state
            xy.append((s.x, s.y))
            speed.append(s.vx)
            t.append(world.time)
            state.append((s.x, s.y, s.yaw, s.vx, s.vy, s.yaw_rate))
    finally:
        stack.close()
    laps = world.timer.laps
    return Trace(
        np.array(xy),
        np.array(speed),
        laps[0] if laps else None,
        world.crash is not None,
        np.array(t),
        np.array(state),
    )


def truth_replay(
    truth: Trace, segments: list[Segment], base: Config, values: dict[str, float]
) -> dict[str, float]:
    """The model with ``values`` driven by each segment's recorded commands from the true
    state at its start: its speed and LiDAR path against the true car's (no scan matching
    in the comparison, so it shows the model alone)."""
    car, sim = configs(base.car, base.sim, values)
    mount = base.lidar.mount_x
    speed_err, path_err = [], []
    for seg in segments:
        st = np.array([np.interp(seg.scan_t, truth.t, truth.state[:, k]) for k in range(6)]).T
        x, y, yaw = st[:, 0], st[:, 1], np.unwrap(st[:, 2])
        lidar = np.column_stack((x + mount * np.cos(yaw), y + mount * np.sin(yaw), yaw))
        rel = np.array([se2.between(lidar[0], q) for q in lidar])
        r = rollout(seg, car, sim, (st[0, 3], st[0, 4], st[0, 5]), mount)
        n = min(len(r.lidar), len(rel))
        path_err.append(np.hypot(*(r.lidar[:n, :2] - rel[:n, :2]).T))
        speed_err.append(r.speed - np.interp(r.speed_t, truth.t, truth.state[:, 3]))
    cat = np.concatenate
    return {
        "speed_rms": float(np.sqrt(np.mean(cat(speed_err) ** 2))),
        "path_rms": float(np.sqrt(np.mean(cat(path_err) ** 2))),
    }


def _travelled(xy: np.ndarray) -> np.ndarray:
    return np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))))


def compare(ref: Trace, other: Trace) -> dict[str, float]:
    """``other`` against ``ref`` at the same distance travelled (the lap starts and ends at
    the same place, so the nearest point alone would pair the start with the finish):
    RMS of the speed difference there, and of the distance from ``other``'s position to
    ``ref``'s path within 2 m either side of it."""
    d_ref, d_other = _travelled(ref.xy), _travelled(other.xy)
    keep = d_other <= d_ref[-1]
    d_other, xy, speed = d_other[keep], other.xy[keep], other.speed[keep]
    ref_speed = np.interp(d_other, d_ref, ref.speed)
    lo = np.searchsorted(d_ref, d_other - 2.0)
    hi = np.searchsorted(d_ref, d_other + 2.0)
    gaps = np.empty(len(xy))
    for k in range(len(xy)):
        near = ref.xy[lo[k] : max(hi[k], lo[k] + 1)]
        gaps[k] = float(np.min(np.hypot(*(near - xy[k]).T)))
    return {
        "path_rms": float(np.sqrt(np.mean(gaps**2))),
        "speed_rms": float(np.sqrt(np.mean((speed - ref_speed) ** 2))),
    }


def _in_sigma(
    err: dict[str, float],
    sigma: dict[str, float],
    identified: dict[str, bool],
    truth: dict[str, float],
    base: Config,
) -> dict[str, float | None]:
    """Each identified constant's error in units of its σ (in the error's own units)."""
    out: dict[str, float | None] = {}
    for name, e in err.items():
        sg = sigma.get(name, float("nan"))
        if name == "servo_center":
            sg = sg / abs(base.car.servo_gain)
        elif name not in ("mu", "rear_mu"):
            sg = sg / truth[name]
        out[name] = abs(e) / sg if identified.get(name) and sg > 0 else None
    return out


def one(
    k: int, rng: np.random.Generator, args: argparse.Namespace, folder: Path
) -> dict[str, object]:
    base = Config()
    truth = draw(rng, base)
    world_cfg = true_config(base, truth, args.noise, args.dropout)
    seed = int(rng.integers(1 << 30))
    cal = folder / f"cal{k}.mcap"
    store = ParamStore(LiveParams())
    t0 = time.perf_counter()
    drive = simulate_calibration(
        World(load_track("arena"), world_cfg, seed=seed), world_cfg, store, cal
    )
    t_drive = time.perf_counter() - t0
    t0 = time.perf_counter()
    ident = identify([cal], base, SysidOptions(fit=FitOptions(workers=1)))
    t_fit = time.perf_counter() - t0
    err = errors(truth, ident.result.values, base)
    # The held-out lap: the true car, recorded; replayed in segments and driven again.
    lap_file = folder / f"lap{k}.mcap"
    true_lap = drive_lap(world_cfg, seed + 1, lap_file)
    lap_drive = load_drive(lap_file, base.car)
    mount = base.lidar.mount_x
    segs = cut_segments(lap_drive, track_motion(lap_drive), 0, mount)
    seg_fit = summary([replay(s, base.car, base.sim, ident.result.values, mount) for s in segs])
    seg_cfg = summary(
        [replay(s, base.car, base.sim, current_values(base.car, base.sim), mount) for s in segs]
    )
    model_fit = truth_replay(true_lap, segs, base, ident.result.values)
    model_def = truth_replay(true_lap, segs, base, current_values(base.car, base.sim))
    fitted = fitted_config(base, ident.result.values, args.noise, args.dropout)
    defaults = fitted_config(base, current_values(base.car, base.sim), args.noise, args.dropout)
    lap_fit = drive_lap(fitted, seed + 1, None)
    lap_def = drive_lap(defaults, seed + 1, None)
    # The floor of the closed-loop comparison: the true car itself, driven again with
    # other LiDAR noise (WF5 reacts to it), against its first lap.
    lap_again = drive_lap(world_cfg, seed + 2, None)
    res = ident.result
    sigma = dict(res.sigma)
    sigma["rear_mu"] = float(
        np.hypot(
            res.values["rear_grip"] * sigma.get("mu", 0.0),
            res.values["mu"] * sigma.get("rear_grip", 0.0),
        )
    )
    identified = dict(res.identified)
    identified["rear_mu"] = bool(identified.get("mu")) and bool(identified.get("rear_grip"))
    banded = dict(res.sigma_banded)
    banded["rear_mu"] = float(
        np.hypot(
            res.values["rear_grip"] * banded.get("mu", 0.0),
            res.values["mu"] * banded.get("rear_grip", 0.0),
        )
    )
    in_sigma = _in_sigma(err, sigma, identified, truth, base)
    in_banded = _in_sigma(err, banded, identified, truth, base)
    return {
        "draw": k,
        "drive": {
            "outcome": drive.outcome,
            "elapsed_s": round(drive.elapsed, 1),
            "distance_m": round(drive.distance, 1),
            "v_max": round(drive.v_max, 2),
            "crashed": drive.crashed,
        },
        "truth": truth,
        "fitted": ident.result.values,
        "sigma": ident.result.sigma,
        "identified": identified,
        "at_limit_s": list(res.at_limit),
        "notes": res.notes,
        "error": err,
        "error_in_sigma": in_sigma,
        "error_in_banded_sigma": in_banded,
        "search": res.search,
        "all_within": all(within(n, e, args.scale) for n, e in err.items()),
        "outside": [n for n, e in err.items() if not within(n, e, args.scale)],
        "held_segments": {"n": len(segs), "fitted": seg_fit, "defaults": seg_cfg},
        "held_segments_truth": {"fitted": model_fit, "defaults": model_def},
        "held_lap": {
            "true_lap_s": true_lap.lap,
            "fitted_lap_s": lap_fit.lap,
            "defaults_lap_s": lap_def.lap,
            "fitted": compare(true_lap, lap_fit),
            "defaults": compare(true_lap, lap_def),
            "true_again": compare(true_lap, lap_again),
            "true_again_lap_s": lap_again.lap,
            "crashed": [true_lap.crashed, lap_fit.crashed, lap_def.crashed, lap_again.crashed],
        },
        "seconds": {"drive": round(t_drive, 1), "fit": round(t_fit, 1)},
        "nfev": ident.result.nfev,
    }


def show(r: dict[str, object], scale: float) -> None:
    err = r["error"]
    assert isinstance(err, dict)
    parts = []
    for name, e in err.items():
        unit = "" if name in ("mu", "rear_mu") else (" rad" if name == "servo_center" else "")
        shown = f"{e:+.4f}{unit}" if name in ("mu", "rear_mu", "servo_center") else f"{e:+.2%}"
        flag = "" if within(name, e, scale) else " !"
        parts.append(f"{name} {shown}{flag}")
    print(f"draw {r['draw']}: drive {r['drive']}", file=sys.stderr)
    print("  " + ", ".join(parts), file=sys.stderr)
    print(f"  identified {r['identified']}, at limit {r['at_limit_s']} s", file=sys.stderr)
    print(f"  |error| / sigma {r['error_in_sigma']}", file=sys.stderr)
    print(f"  |error| / banded sigma {r['error_in_banded_sigma']}", file=sys.stderr)
    print(f"  start search {r['search']}", file=sys.stderr)
    print(f"  notes {r['notes']}", file=sys.stderr)
    print(f"  held segments {r['held_segments']}", file=sys.stderr)
    print(f"  from the truth {r['held_segments_truth']}", file=sys.stderr)
    print(f"  held lap {r['held_lap']}  ({r['seconds']})", file=sys.stderr)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--draws", type=int, default=3)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--noise", type=float, default=0.01, help="LiDAR range noise, m (1 σ)")
    p.add_argument("--dropout", type=float, default=0.0, help="share of beams lost")
    p.add_argument("--json", type=Path, help="write every draw's figures here")
    args = p.parse_args()
    # With the noise and dropouts of the second figure the bounds are twice as wide.
    args.scale = 2.0 if args.noise > 0.015 or args.dropout > 0.0 else 1.0
    rng = np.random.default_rng(args.seed)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.draws):
            r = one(k, rng, args, Path(tmp))
            show(r, args.scale)
            results.append(r)
    worst = {
        name: max(abs(float(r["error"][name])) for r in results)  # type: ignore[index]
        for name in results[0]["error"]  # type: ignore[union-attr]
    }
    held = [r["held_lap"] for r in results]
    segs = [r["held_segments"] for r in results]
    ratios = [
        float(v)
        for r in results
        for v in r["error_in_sigma"].values()  # type: ignore[attr-defined]
        if v is not None
    ]
    out = {
        "draws": len(results),
        "identified_within_1_sigma": sum(v <= 1.0 for v in ratios) / max(1, len(ratios)),
        "identified_within_2_sigma": sum(v <= 2.0 for v in ratios) / max(1, len(ratios)),
        "noise": args.noise,
        "dropout": args.dropout,
        "bound_scale": args.scale,
        "worst_error": worst,
        "draws_all_within": sum(bool(r["all_within"]) for r in results),
        "lap_speed_rms_max": max(h["fitted"]["speed_rms"] for h in held),  # type: ignore[index]
        "lap_path_rms_max": max(h["fitted"]["path_rms"] for h in held),  # type: ignore[index]
        "model_speed_rms_max": max(
            r["held_segments_truth"]["fitted"]["speed_rms"]  # type: ignore[index]
            for r in results
        ),
        "model_path_rms_max": max(
            r["held_segments_truth"]["fitted"]["path_rms"]  # type: ignore[index]
            for r in results
        ),
        "segment_speed_rms_max": max(s["fitted"]["speed_rms"] for s in segs),  # type: ignore[index]
        "segment_path_rms_max": max(s["fitted"]["path_rms"] for s in segs),  # type: ignore[index]
        "segment_wheel_speed_rms_max": max(
            s["fitted"]["wheel_speed_rms"]  # type: ignore[index]
            for s in segs
        ),
    }
    print(json.dumps(out, indent=1))
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1, default=str))
    return 0 if out["draws_all_within"] == len(results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
