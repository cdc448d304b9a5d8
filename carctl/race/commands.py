"""``carctl map save|show|list``, maps for ``carctl track info`` and ``--raceline``.

Maps live under ``paths.data_dir``/``maps``; a name without a folder or suffix is looked up
there. ``map save NAME --track T`` maps track T in the fast simulator (the race driver's
WF5 mapping lap, its loop closure and pose-graph correction) and saves the result, so a
map can be made and inspected without the car; ``--from FILE`` stores an existing map file
under NAME after checking it.
"""

from __future__ import annotations

import argparse
import json
import sys
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from carctl.config import Config, load_config
from carctl.control import Controller
from carctl.errors import UsageError
from carctl.params import ParamStore
from carctl.pipeline import geometry as geo
from carctl.pipeline.race.driver import RaceDriver
from carctl.pipeline.race.raceline import Corridor, plan_raceline
from carctl.pipeline.race.racemap import RaceMap
from carctl.pipeline.speed_profile import CarLimits
from carctl.race.mapfile import SUFFIX, MapFileError, is_map_file, load_map, save_map
from carctl.sim.runner import SimSession, StackPilot
from carctl.sim.track import Track, load_track, track_from_centerline
from carctl.sim.world import World

MAPS_DIR = "maps"
KEEP_OUT_MARGIN = 0.1
"""m beyond half the car's width that ``--raceline`` keeps from the walls (the driver's
default ``race_safety_margin``)."""


def maps_dir(config: Config) -> Path:
    return config.paths.under(MAPS_DIR)


def resolve_map(spec: str, config: Config) -> Path:
    """A path as given, or a name under the maps folder (``.npz`` added)."""
    path = Path(spec).expanduser()
    if path.exists() or "/" in spec:
        return path
    name = spec if spec.endswith(SUFFIX) else spec + SUFFIX
    return maps_dir(config) / name


def map_track(race_map: RaceMap, name: str, source: str) -> Track:
    """A race map as a simulator track: its corridor's centre line and widths."""
    c = race_map.corridor
    return track_from_centerline(c.center, c.width_left, c.width_right, name, source)


def track_for(spec: str, config: Config) -> Track:
    """A built-in track, a track file, or a race map file."""
    if is_map_file(spec):
        path = resolve_map(spec, config)
        return map_track(load_map(path), path.stem, str(path))
    return load_track(spec)


def raceline_figures(track: Track, mu: float, config: Config) -> dict[str, Any]:
    """The minimum-curvature raceline's lap time for ``carctl track info --raceline``."""
    keep_out = config.car.width / 2.0 + KEEP_OUT_MARGIN
    corridor = Corridor(track.centerline, track.width_left, track.width_right)
    line = plan_raceline(corridor, keep_out, mu, CarLimits.of(config.car, config.sim))
    return {
        "raceline_keep_out_m": round(keep_out, 3),
        "raceline_length_m": round(line.length, 3),
        "raceline_lap_s": round(line.lap_time, 3),
        "raceline_v_max_mps": round(float(line.v.max()), 3),
        "raceline_v_min_mps": round(float(line.v.min()), 3),
    }


def map_summary(race_map: RaceMap, path: Path) -> dict[str, Any]:
    occ = race_map.occupancy
    c = race_map.corridor
    return {
        "file": str(path),
        "length_m": round(geo.loop_length(c.center), 3),
        "width_min_m": round(float((c.width_left + c.width_right).min()), 3),
        "width_mean_m": round(float((c.width_left + c.width_right).mean()), 3),
        "wall_cells": int(occ.walls().sum()),
        "grid": f"{occ.spec.width} x {occ.spec.height} cells of {occ.spec.resolution} m",
        "meta": race_map.meta,
    }


def map_lap(track_spec: str, config: Config, seed: int, mu: float | None) -> RaceMap:
    """Drive the race driver's mapping lap in the fast simulator until its map is built."""
    track = load_track(track_spec)
    world = World(track, config, mu=mu, seed=seed)
    store = ParamStore()
    store.set("general.driver", "race")
    driver = RaceDriver(config.car, mount_x=config.lidar.mount_x, sim=config.sim)
    pilot = StackPilot(driver, store, Controller(config.car))
    session = SimSession(world, pilot, 3, track_name=track.name, driver_name="race")
    while not session.done and driver.race_map is None:
        session.step()
    if driver.race_map is None:
        raise UsageError("--track", track_spec, f"no map: the mapping run ended ({session.ended})")
    meta = dict(driver.race_map.meta)
    meta.update(track=track.name, seed=seed, created=datetime.now().isoformat(timespec="seconds"))
    return RaceMap(
        driver.race_map.occupancy,
        driver.race_map.corridor,
        driver.race_map.path,
        driver.race_map.start,
        meta,
    )


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    m = sub.add_parser("map", help="race maps: save, show, list (under data_dir/maps)")
    msub = m.add_subparsers(dest="map_command", required=True)
    save = msub.add_parser("save", help="store a map under a name")
    save.add_argument("name", help="map name (a file under data_dir/maps) or a path")
    src = save.add_mutually_exclusive_group(required=True)
    src.add_argument("--track", help="map this track in the fast simulator")
    src.add_argument("--from", dest="from_file", type=Path, help="an existing map file")
    save.add_argument("--seed", type=int, default=0, help="simulator seed (with --track)")
    save.add_argument("--mu", type=float, default=None, help="simulated friction (--track)")
    save.add_argument("--config", type=Path, help="configuration file (TOML)")
    show = msub.add_parser("show", help="what a map holds")
    show.add_argument("map", help="map name or file")
    show.add_argument("--json", action="store_true", help="JSON output")
    show.add_argument("--config", type=Path, help="configuration file (TOML)")
    lst = msub.add_parser("list", help="the maps under data_dir/maps")
    lst.add_argument("--json", action="store_true", help="JSON output")
    lst.add_argument("--config", type=Path, help="configuration file (TOML)")


def cmd_map(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    if args.map_command == "save":
        dest = resolve_map(args.name, config)
        if args.track is not None:
            race_map = map_lap(args.track, config, args.seed, args.mu)
        else:
            race_map = load_map(args.from_file)
        save_map(race_map, dest)
        print(f"saved {dest}")
        return 0
    if args.map_command == "show":
        path = resolve_map(args.map, config)
        summary = map_summary(load_map(path), path)
        _print(summary, args.json)
        return 0
    rows = []
    folder = maps_dir(config)
    for path in sorted(folder.glob(f"*{SUFFIX}")) if folder.is_dir() else []:
        try:
            s = map_summary(load_map(path), path)
            rows.append({"name": path.stem, "length_m": s["length_m"], "file": str(path)})
        except MapFileError as exc:
            rows.append({"name": path.stem, "error": exc.reason, "file": str(path)})
    if args.json:
        print(json.dumps(rows))
    else:
        for r in rows:
            what = f"{r['length_m']:8.1f} m" if "length_m" in r else f"unreadable: {r['error']}"
            print(f"{r['name']:<24} {what}  {r['file']}")
        if not rows:
            print(f"no maps in {folder}", file=sys.stderr)
    return 0


def _print(data: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print(json.dumps(data))
        return
    for key, value in data.items():
        print(f"{key:>14}: {value}")


def loaded_driver(spec: str, config: Config) -> RaceDriver:
    """The race driver on a saved map (``--map``): no mapping lap, it starts by
    relocalising where the map's mapping began."""
    race_map = load_map(resolve_map(spec, config))
    return RaceDriver(config.car, race_map, mount_x=config.lidar.mount_x, sim=config.sim)


def track_map(track: Track, origin: np.ndarray) -> RaceMap:
    """A race map of a simulator track's true walls, in the frame of the LiDAR pose
    ``origin`` (as a mapping lap started there would make it): for tests and benchmarks."""
    from carctl.pipeline.race import se2
    from carctl.pipeline.race.gridmap import MIN_HITS, Occupancy

    inv = se2.inverse(origin)
    walls = np.vstack([geo.densify(track.left_wall, 0.02), geo.densify(track.right_wall, 0.02)])
    pts = se2.transform(inv, walls)
    occ = Occupancy.from_points(np.vstack([pts] * MIN_HITS))
    center = se2.transform(inv, track.centerline)
    corridor = Corridor(center, track.width_left, track.width_right)
    return RaceMap(occ, corridor, center, se2.pose(0.0, 0.0, 0.0), {"track": track.name})


def wall_rms(race_map: RaceMap, track: Track, origin: np.ndarray) -> float:
    """RMS distance (m) of the map's wall points, placed by ``origin`` (the LiDAR's pose at
    the start of mapping, in the track's frame), to the track's true walls."""
    from carctl.pipeline.race import se2

    pts = se2.transform(origin, race_map.wall_points())
    d = geo.point_segment_distance(pts, track.wall_segments)
    return float(np.sqrt(np.mean(d * d)))
