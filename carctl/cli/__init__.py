"""The ``carctl`` command line: one registry of subcommands, each in its own module.

Exit codes: 0 ok, 2 bad usage or invalid configuration (file, key and reason on stderr),
1 runtime failure.
"""

from __future__ import annotations

import argparse
import sys

from carctl.cli import learn, map, replay, report, run, sim, tools, track, tune
from carctl.cli.common import Command
from carctl.errors import UsageError

COMMANDS: tuple[Command, ...] = (
    sim.COMMAND,
    run.COMMAND,
    track.COMMAND,
    map.COMMAND,
    report.COMMAND,
    tools.DOCTOR,
    tools.SERVICE,
    replay.COMMAND,
    learn.COMMAND,
    tools.BENCH,
    tools.CERT,
    tune.COMMAND,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="carctl", description="Autonomous F1/10 race car software and its simulator."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        p = sub.add_parser(command.name, help=command.help)
        command.configure(p)
        p.set_defaults(handler=command.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        code: int = args.handler(args)
        return code
    except UsageError as exc:
        print(f"carctl: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a port in use, a device that cannot be opened, a full disk
        print(f"carctl: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
