"""What several subcommands share: one ``Command`` shape for the registry, and the one
parser of ``--config``/``--params``/``--set`` and the logging, telemetry and record options.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from carctl.config import Config
from carctl.daemon.logs import LEVELS
from carctl.errors import UsageError
from carctl.params import GROUPS, LiveParams, ParamStore, parse_value, read_params_file, resolve


@dataclass(frozen=True)
class Command:
    """One ``carctl`` subcommand: its name, help line, options and what it does."""

    name: str
    help: str
    configure: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


def add_config(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, help="configuration file (TOML)")


def add_params(p: argparse.ArgumentParser, *, what: str = "to start from") -> None:
    """``--params FILE`` and ``--set NAME=VALUE`` (repeatable), parsed by :func:`overrides`."""
    p.add_argument("--params", type=Path, help=f"live parameter file (JSON) {what}")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a live parameter (repeatable), e.g. --set max_speed=6",
    )


def add_outputs(p: argparse.ArgumentParser) -> None:
    p.add_argument("--telemetry", type=Path, help="write the telemetry CSV to this file")
    p.add_argument("--record", type=Path, help="record the run into this MCAP file")


def add_log_level(p: argparse.ArgumentParser, default: str) -> None:
    p.add_argument("--log-level", choices=LEVELS, help=f"log level (default: {default})")


def add_common(p: argparse.ArgumentParser, *, log_default: str) -> None:
    """The options every driving command (``run``, ``sim``) understands."""
    add_config(p)
    add_params(p)
    add_outputs(p)
    add_log_level(p, log_default)


def parse_sets(items: list[str]) -> dict[str, Any]:
    """``--set`` items as ``{"group.name": value}``; unknown names stop with the reason."""
    out: dict[str, Any] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise UsageError("--set", item, "expected NAME=VALUE")
        g, p = resolve(name.strip(), "--set")
        out[f"{g}.{p}"] = parse_value(value.strip())
    return out


def params_file_changes(path: Path) -> dict[str, Any]:
    """Only the keys a parameter file names, as ``{"group.name": value}`` (validated)."""
    read_params_file(path)  # a bad file fails here with file, key and reason
    data = json.loads(path.read_text(encoding="utf-8"))
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key in GROUPS and isinstance(value, dict):
            out.update({f"{key}.{name}": v for name, v in value.items()})
        else:
            g, p = resolve(key, str(path))
            out[f"{g}.{p}"] = value
    return out


def overrides(args: argparse.Namespace) -> dict[str, Any]:
    """``--params`` (only the keys the file names), then ``--set``, then ``--driver``."""
    out: dict[str, Any] = {}
    if getattr(args, "params", None) is not None:
        out.update(params_file_changes(args.params))
    out.update(parse_sets(getattr(args, "set", [])))
    if getattr(args, "driver", None):
        out["general.driver"] = args.driver
    return out


def build_store(args: argparse.Namespace, persist_to: Path | None = None) -> ParamStore:
    """Defaults, then the persisted file (``persist_to``, the car's), then ``--params``,
    then ``--set`` and ``--driver``; with ``persist_to`` every later change is written
    back atomically."""
    values = LiveParams()
    if persist_to is not None and persist_to.exists():
        values = read_params_file(persist_to, values)
    if getattr(args, "params", None) is not None:
        values = read_params_file(args.params, values)
    store = ParamStore(values, persist_to=persist_to)
    changes = parse_sets(getattr(args, "set", []))
    if getattr(args, "driver", None):
        changes["general.driver"] = args.driver
    if changes:
        store.update(changes, "--set")
    return store


def mu_of(args: argparse.Namespace, config: Config) -> float:
    """``--mu`` or the configured floor friction, checked."""
    mu = config.sim.mu if getattr(args, "mu", None) is None else args.mu
    if not 0.0 < mu <= 2.0:
        raise UsageError("--mu", str(mu), "must be in (0, 2]")
    return float(mu)
