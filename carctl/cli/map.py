"""``carctl map save|show|list``: race maps under ``paths.data_dir``/``maps``.

A name without a folder or suffix is looked up there. ``map save NAME --track T`` maps
track T in the fast simulator (the race driver's WF5 mapping lap, its loop closure and
pose-graph correction) and saves the result, so a map can be made and inspected without
the car; ``--from FILE`` stores an existing map file under NAME after checking it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from carctl.cli.common import Command
from carctl.config import load_config
from carctl.maps.mapfile import SUFFIX, MapFileError, load_map, save_map
from carctl.maps.store import maps_dir, resolve_map
from carctl.pipeline import geometry as geo
from carctl.pipeline.race.racemap import RaceMap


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


def configure(m: argparse.ArgumentParser) -> None:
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


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    if args.map_command == "save":
        dest = resolve_map(args.name, config)
        if args.track is not None:
            from carctl.stack.mapping import map_lap  # the simulator, only for --track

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


COMMAND = Command("map", "race maps: save, show, list (under data_dir/maps)", configure, run)
