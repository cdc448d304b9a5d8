"""``carctl run``: the car (what systemd starts). No ``--autodrive`` here: safety rule 4."""

from __future__ import annotations

import argparse
import asyncio
from datetime import datetime

from carctl.cli.common import Command, add_common, build_store
from carctl.config import load_config
from carctl.daemon.logs import configure_logging
from carctl.maps.store import loaded_driver
from carctl.record.recorder import check_record_path
from carctl.stack.car import CarRun, run_car
from carctl.telemetry.sink import TelemetrySink


def configure(p: argparse.ArgumentParser) -> None:
    add_common(p, log_default="[log] level")
    p.add_argument("--map", default=None, help="race driver on a saved map (name or file)")


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    configure_logging(args.log_level or config.log.level, config.log.levels)
    store = build_store(args, persist_to=config.paths.resolved_params_file())
    if args.record is not None:
        check_record_path(args.record)
    driver = None
    if args.map is not None:
        store.set("general.driver", "race", "--map")
        driver = loaded_driver(args.map, config)
    # A CSV per run under the data folder ([telemetry] enabled, as the HUD's runs page
    # lists them), or the one --telemetry names.
    wanted = args.telemetry is not None or config.telemetry.enabled
    sink = TelemetrySink(config, args.telemetry, datetime.now()) if wanted else None
    run = CarRun(telemetry=sink, record=args.record, driver=driver)
    return asyncio.run(run_car(config, store, run))


COMMAND = Command("run", "drive the car: real LiDAR, VESC and gamepad", configure, run)
