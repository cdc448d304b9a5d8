"""``carctl report RUN.csv [RUN2.csv …] -o report.html``: one offline HTML file."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from carctl.cli.common import Command
from carctl.report.html import generate_report


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", type=Path, help="telemetry CSV or seed .dat files")
    p.add_argument("-o", "--output", type=Path, default=Path("report.html"))


def cmd_report(paths: list[Path], out: Path) -> int:
    """Write the report; 0 on success, 2 for unreadable or unusable input (message on stderr)."""
    if not paths:
        print("carctl report: give at least one run (CSV or .dat)", file=sys.stderr)
        return 2
    for path in paths:
        if not path.is_file():
            print(f"carctl report: {path}: no such file", file=sys.stderr)
            return 2
    try:
        generate_report(paths, out)
    except (OSError, ValueError) as exc:
        print(f"carctl report: {exc}", file=sys.stderr)
        return 2
    print(f"Report: {out}")
    return 0


def run(args: argparse.Namespace) -> int:
    return cmd_report(args.runs, args.output)


COMMAND = Command("report", "HTML report of telemetry runs (offline, one file)", configure, run)
