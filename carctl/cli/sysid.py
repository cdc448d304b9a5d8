"""``carctl sysid RECORDING.mcap …``: the simulator's car fitted to recorded drives.

Prints the constants as configured and as fitted (± one standard deviation) and how well
the fit replays held-out segments; ``--out`` writes the [car]/[sim] fragment for
``--config``, ``--report`` the HTML report. A recording that cannot show the car (not a
recording, made before per-tick commands were recorded, too short, the car barely moving)
is refused with the reason (exit 2) and nothing is written.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from carctl.cli.common import Command, add_config, add_log_level
from carctl.config import Config, load_config
from carctl.daemon.logs import configure_logging
from carctl.errors import UsageError

if TYPE_CHECKING:
    from carctl.sysid.session import Identification


def add_fit_options(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """What ``sysid`` and the calibration commands share."""
    p.add_argument("--out", type=Path, help="write the fitted [car]/[sim] fragment (TOML) here")
    p.add_argument("--report", type=Path, help="write the HTML report of the fit here")
    p.add_argument(
        "--hold-out",
        type=float,
        default=0.25,
        help="share of the segments replayed, not fitted (0-0.5, default 0.25)",
    )
    p.add_argument(
        "--max-iterations", type=int, default=60, help="least-squares evaluations (default 60)"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=min(4, os.cpu_count() or 1),
        help="processes for the fit's Jacobian (default: the CPUs, at most 4)",
    )


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("recordings", nargs="+", type=Path, metavar="RECORDING.mcap")
    add_config(p)
    add_fit_options(p)
    p.add_argument("--json", action="store_true", help="print one JSON object with the fit")
    add_log_level(p, "warning")


def fit_recordings(
    paths: list[Path], config: Config, args: argparse.Namespace, quiet: bool = False
) -> Identification:
    """Fit, print, write what was asked; refusals raise (exit 2)."""
    from carctl.sysid.fit import FitOptions
    from carctl.sysid.session import SysidOptions, identify, summary_lines, write_outputs

    if args.max_iterations < 1:
        raise UsageError("--max-iterations", str(args.max_iterations), "must be at least 1")
    if args.workers < 1:
        raise UsageError("--workers", str(args.workers), "must be at least 1")
    for path in (args.out, args.report):
        if path is not None and path.is_dir():
            raise UsageError(str(path), "", "is a directory; give a file name")
    opts = SysidOptions(
        hold_out=args.hold_out, fit=FitOptions(max_nfev=args.max_iterations, workers=args.workers)
    )
    out = sys.stderr if quiet else sys.stdout

    def say(line: str) -> None:
        print(line, file=out, flush=True)

    ident = identify(paths, config, opts, say=say)
    write_outputs(ident, config, args.out, args.report)
    for line in summary_lines(ident):
        say(line)
    if args.out is not None:
        say(f"Fragment: {args.out} (use with --config)")
    if args.report is not None:
        say(f"Report: {args.report}")
    return ident


def to_json(ident: Identification) -> dict[str, Any]:
    r = ident.result
    return {
        "recordings": [str(p) for p in ident.sources],
        "segments": {"fitted": len(ident.fitted_segments), "held_out": len(ident.held)},
        "values": r.values,
        "sigma": {k: v for k, v in r.sigma.items()},
        "identified": r.identified,
        "configured": r.start,
        "fitted": ident.fitted_figures,
        "held_out": ident.held_figures,
        "notes": r.notes,
    }


def run(args: argparse.Namespace) -> int:
    configure_logging(args.log_level or "warning")
    config = load_config(args.config)
    ident = fit_recordings(list(args.recordings), config, args, quiet=args.json)
    if args.json:
        print(json.dumps(to_json(ident), allow_nan=True))
    return 0


COMMAND = Command("sysid", "fit the simulator's car constants to recorded drives", configure, run)
