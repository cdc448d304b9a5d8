"""``carctl track info TRACK``: a track's figures and its friction-limited lap time."""

from __future__ import annotations

import argparse
import json

from carctl.cli.common import Command, add_config, mu_of
from carctl.config import load_config


def configure(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="track_command", required=True)
    info = sub.add_parser("info", help="track figures and the physical lap-time limit")
    info.add_argument("track", help="built-in track name or a .json/.csv file")
    add_config(info)
    info.add_argument("--mu", type=float, default=None, help="friction coefficient")
    info.add_argument("--json", action="store_true", help="JSON output (with the profile)")


def run(args: argparse.Namespace) -> int:
    from carctl.sim.profile import track_figures
    from carctl.sim.track import load_track

    config = load_config(args.config)
    track = load_track(args.track)
    figures = track_figures(track, mu_of(args, config), config.car, config.sim)
    if args.json:
        print(json.dumps(figures))
        return 0
    for key, value in figures.items():
        if key != "profile":
            print(f"{key:>30}: {value}")
    return 0


COMMAND = Command("track", "track tools", configure, run)
