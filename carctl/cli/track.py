"""``carctl track info TRACK [--raceline]``: a track's figures, its friction-limited lap
time, and the minimum-curvature raceline's. TRACK may be a built-in name, a track file or
a race map (``carctl map``)."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING, Any

from carctl.cli.common import Command, add_config, mu_of
from carctl.config import Config, load_config

if TYPE_CHECKING:
    from carctl.sim.track import Track

KEEP_OUT_MARGIN = 0.1
"""m beyond half the car's width that ``--raceline`` keeps from the walls (the race
driver's default ``race_safety_margin``)."""


def configure(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="track_command", required=True)
    info = sub.add_parser("info", help="track figures and the physical lap-time limit")
    info.add_argument("track", help="built-in track name, a .json/.csv file or a race map")
    add_config(info)
    info.add_argument("--mu", type=float, default=None, help="friction coefficient")
    info.add_argument("--json", action="store_true", help="JSON output (with the profile)")
    info.add_argument("--raceline", action="store_true", help="also the raceline's lap time")


def track_for(spec: str, config: Config) -> Track:
    """A built-in track, a track file, or a race map file (its corridor as the track)."""
    from carctl.maps.mapfile import is_map_file, load_map
    from carctl.maps.store import resolve_map
    from carctl.sim.track import load_track, track_from_centerline

    if is_map_file(spec):
        path = resolve_map(spec, config)
        c = load_map(path).corridor
        return track_from_centerline(c.center, c.width_left, c.width_right, path.stem, str(path))
    return load_track(spec)


def raceline_figures(track: Track, mu: float, config: Config) -> dict[str, Any]:
    """The minimum-curvature raceline's lap time, ``KEEP_OUT_MARGIN`` from the walls."""
    from carctl.pipeline.race.raceline import Corridor, plan_raceline
    from carctl.pipeline.speed_profile import CarLimits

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


def run(args: argparse.Namespace) -> int:
    from carctl.sim.profile import track_figures

    config = load_config(args.config)
    track = track_for(args.track, config)
    mu = mu_of(args, config)
    figures = track_figures(track, mu, config.car, config.sim)
    if args.raceline:
        figures.update(raceline_figures(track, mu, config))
    if args.json:
        print(json.dumps(figures))
        return 0
    for key, value in figures.items():
        if key != "profile":
            print(f"{key:>30}: {value}")
    return 0


COMMAND = Command("track", "track tools", configure, run)
