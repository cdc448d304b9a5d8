"""``carctl report RUN.csv [RUN2.csv …] -o report.html``: the function cli.py calls."""

from __future__ import annotations

import sys
from pathlib import Path

from carctl.report.html import generate_report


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
