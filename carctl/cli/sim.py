"""``carctl sim``: the simulator with the car's full stack, in every mode.

Fast mode (``--headless``) steps the world and the car's core on one simulated clock;
``--headless --protocol`` and the interactive default run the car's stack in real time
against the fake devices; ``--devices-only`` serves the fakes alone. All of them drive with
the same safety supervisor, so every printed lap is one the car's e-stop allowed.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from carctl.cli.calibrate import add_calibration_options
from carctl.cli.common import Command, add_common, build_store, mu_of, overrides
from carctl.config import Config, load_config
from carctl.daemon.logs import configure_logging
from carctl.errors import UsageError
from carctl.pipeline.registry import DRIVERS
from carctl.record.recorder import check_record_path
from carctl.telemetry.sink import TelemetrySink

if TYPE_CHECKING:
    from carctl.params import ParamStore
    from carctl.pipeline.base import Driver
    from carctl.sim.obstacles import Box
    from carctl.sim.runner import RunResult
    from carctl.sim.track import Track
    from carctl.sim.world import World
    from carctl.stack.field import OpponentSpec


def configure(p: argparse.ArgumentParser) -> None:
    add_common(p, log_default="warning")
    p.add_argument("--headless", action="store_true", help="fast mode: stepped clock, no HUD")
    p.add_argument("--laps", type=int, default=None, help="laps to drive (headless: 10)")
    p.add_argument(
        "--track", default=None, help="built-in track name, hairpin:R[:W] or a .json/.csv file"
    )
    p.add_argument("--driver", choices=sorted(DRIVERS), help="driver (live parameter)")
    p.add_argument("--mu", type=float, default=None, help="simulated friction coefficient")
    p.add_argument("--obstacles", default=None, help="boxes: JSON file or auto:N[:SEED]")
    p.add_argument("--seed", type=int, default=0, help="random seed (noise, placement)")
    p.add_argument("--json", action="store_true", help="print one JSON result at the end")
    p.add_argument(
        "--autodrive", action="store_true", help="drive without a dead-man (simulation only)"
    )
    p.add_argument(
        "--protocol",
        action="store_true",
        help="with --headless: real time through the car's drivers and the fake devices",
    )
    p.add_argument(
        "--devices-only",
        action="store_true",
        help="only the simulated car and its fake devices, for an outside controller",
    )
    p.add_argument("--lidar-port", type=int, default=0, help="TCP port of the fake LiDAR")
    p.add_argument(
        "--cars",
        type=int,
        default=1,
        help="with --devices-only: serve this many cars on the track, each with its own "
        "LiDAR (--lidar-port + k) and VESC, --start-gap apart",
    )
    p.add_argument(
        "--drive-only",
        action="store_true",
        help="only the car's stack, against the devices another 'carctl sim --devices-only' "
        "serves at --lidar-port and --vesc-port",
    )
    p.add_argument("--vesc-port", default=None, help="with --drive-only: the VESC's pty")
    p.add_argument("--map", default=None, help="race driver on a saved map (name or file)")
    p.add_argument(
        "--mu-map",
        type=Path,
        default=None,
        help='patches of their own friction: JSON list of {"x", "y", "radius", "mu"}',
    )
    cal = p.add_argument_group("calibration (--calibrate)")
    cal.add_argument(
        "--calibrate",
        action="store_true",
        help="drive the calibration script (in the open-floor arena unless --track), "
        "record it and fit the simulator to it",
    )
    add_calibration_options(cal)
    p.add_argument(
        "--opponents",
        action="append",
        default=[],
        metavar="SPEC",
        help="another car on the track, DRIVER[:NAME=VALUE,...] (live parameters, gap=M, "
        "name=N); repeat for more",
    )
    p.add_argument(
        "--start-gap",
        type=float,
        default=5.0,
        help="m between cars on the grid (opponent k starts k gaps ahead unless gap= says)",
    )


@dataclass(frozen=True)
class _Setup:
    """What every mode of one ``carctl sim`` run shares."""

    config: Config
    store: ParamStore
    track: Track
    world: World
    obstacles: list[Box]
    mu: float
    laps: int
    driver: Driver | None
    opponents: list[OpponentSpec]
    interactive: bool
    out: TextIO


def run(args: argparse.Namespace) -> int:
    configure_logging(args.log_level or "warning")
    config = _config(args)
    if args.calibrate:
        from carctl.cli.calibrate import simulate

        return simulate(args, config)
    if args.drive_only:
        return drive_only(args, config)
    if args.record is not None:
        check_record_path(args.record)
    setup = _setup(args, config)
    if args.headless and not args.protocol:
        return _fast(args, setup)
    return _real_time(args, setup)


def _config(args: argparse.Namespace) -> Config:
    config = load_config(args.config)
    if args.mu_map is None:
        return config
    from carctl.sim.friction import read_mu_map

    patches = read_mu_map(args.mu_map)
    return config.model_copy(update={"sim": config.sim.model_copy(update={"mu_patches": patches})})


def _setup(args: argparse.Namespace, config: Config) -> _Setup:
    # Imported here: `carctl run` builds the same parser and must never load the simulator.
    from carctl.sim.obstacles import parse_obstacles
    from carctl.sim.track import load_track
    from carctl.sim.world import World

    # Tuning from the HUD in the interactive simulator is kept across runs, like on the
    # car but in a file of its own; headless runs start from the defaults, reproducibly.
    interactive = not (args.headless or args.devices_only) and config.web.enabled
    store = build_store(
        args, persist_to=config.paths.resolved_sim_params_file() if interactive else None
    )
    track = load_track(args.track)
    obstacles = parse_obstacles(args.obstacles, track)
    mu = mu_of(args, config)
    laps = args.laps if args.laps is not None else (10 if args.headless else 1000)
    if laps < 1:
        raise UsageError("--laps", str(laps), "must be at least 1")
    if args.lidar_port and not 0 < args.lidar_port < 65536:
        raise UsageError("--lidar-port", str(args.lidar_port), "must be a TCP port (1-65535)")
    world = World(track, config, obstacles, mu=mu, seed=args.seed)
    driver = None
    if args.map is not None:
        from carctl.maps.store import loaded_driver

        store.set("general.driver", "race", "--map")
        driver = loaded_driver(args.map, config)
    from carctl.stack.field import parse_opponent

    opponents = [parse_opponent(text) for text in args.opponents]
    if opponents and "racing.enabled" not in overrides(args):
        store.set("racing.enabled", True, "--opponents")  # race them unless told not to
    out = sys.stderr if args.json else sys.stdout
    return _Setup(
        config, store, track, world, obstacles, mu, laps, driver, opponents, interactive, out
    )


def _fast(args: argparse.Namespace, su: _Setup) -> int:
    """Fast mode: one car, or a field of cars when there are opponents."""
    from carctl.stack.fast import FastOptions, FastStack
    from carctl.stack.field import FieldStack, plan_grid

    options = FastOptions(telemetry=args.telemetry, record=args.record)
    out = su.out
    if su.opponents:
        plan = plan_grid(su.opponents, args.start_gap, su.track, su.config.car.length)
        field = FieldStack(
            su.track, su.config, su.store, plan, obstacles=su.obstacles, mu=su.mu,
            seed=args.seed, driver=su.driver, options=options,
        )  # fmt: skip
        result = field.run(
            su.laps, track_name=su.track.name, on_lap=lambda line: print(line, file=out, flush=True)
        )
    else:
        stack = FastStack(su.world, su.config, su.store, driver=su.driver, options=options)
        result = stack.run(
            su.laps, track_name=su.track.name, on_lap=lambda line: print(line, file=out, flush=True)
        )
    report(result, args.json, out)
    return 0


def _real_time(args: argparse.Namespace, su: _Setup) -> int:
    """The car's stack in real time against the fake devices, or the devices alone."""
    from carctl.sim.runner import Referee
    from carctl.stack.field import build_field, car_grid
    from carctl.stack.simulated import RealTimeOptions, run_field_devices, run_protocol

    autodrive = args.autodrive or args.headless
    if not (autodrive or su.interactive or args.devices_only):
        print(
            "carctl sim: [web] enabled = false and no --autodrive: nothing can hold the "
            "dead-man, so the car would stay LOCKED",
            file=sys.stderr,
        )
        return 2
    track, out = su.track, su.out
    driver_name = su.store.current.general.driver
    if not args.headless:
        what: str = "devices only" if args.devices_only else driver_name
        if su.interactive and not autodrive:
            what += ", drives while the HUD's hold-to-drive is held"
        print(
            f"Simulating {track.name} ({track.length:.1f} m), {what}, mu={su.mu}; Ctrl-C stops",
            file=out,
            flush=True,
        )
    sink = TelemetrySink(su.config, args.telemetry, datetime.now()) if args.telemetry else None
    opts = RealTimeOptions(
        autodrive=autodrive,  # the simulator holds the dead-man (simulation only)
        devices_only=args.devices_only,
        until_done=args.headless or args.laps is not None,
        lidar_port=args.lidar_port,
        status=not args.headless,
        hud=su.interactive,
        record=args.record,
        telemetry=sink,
        out=out,
        driver=su.driver,
    )
    if args.cars > 1:
        if not args.devices_only:
            raise UsageError("--cars", str(args.cars), "only with --devices-only")
        grid = car_grid(args.cars, args.start_gap, track, su.config.car.length)
        served = build_field(track, su.config, grid, su.obstacles, mu=su.mu, seed=args.seed)
        referee = Referee(served.worlds[0], su.laps, track_name=track.name, driver_name="outside")
        result = asyncio.run(run_field_devices(served, referee, opts))
    else:
        referee = Referee(su.world, su.laps, track_name=track.name, driver_name=driver_name)
        result = asyncio.run(run_protocol(su.world, su.config, su.store, referee, opts))
    report(result, args.json, out)
    return 0


def drive_only(args: argparse.Namespace, config: Config) -> int:
    """``--drive-only``: the car's stack against devices served elsewhere on this host."""
    from carctl.stack.simulated import RealTimeOptions, config_for_devices, run_drive_only

    if not 0 < args.lidar_port < 65536:
        raise UsageError("--lidar-port", str(args.lidar_port), "--drive-only needs the port")
    if not args.vesc_port:
        raise UsageError("--vesc-port", "", "--drive-only needs the VESC's pty")
    store = build_store(args)
    sink = TelemetrySink(config, args.telemetry, datetime.now()) if args.telemetry else None
    opts = RealTimeOptions(
        autodrive=args.autodrive, record=args.record, telemetry=sink,
        hud=config.web.enabled and not args.autodrive,
    )  # fmt: skip
    fakes = config_for_devices(config, args.lidar_port, args.vesc_port)
    trips = asyncio.run(run_drive_only(fakes, store, opts))
    print(f"Safety trips: {trips}", flush=True)
    return 0


def report(result: RunResult, as_json: bool, out: TextIO) -> None:
    if result.crash:
        c = result.crash
        print(
            f"Crash at t={c['time']:.2f} s, x={c['x']:.2f} y={c['y']:.2f}, {c['speed']:.2f} m/s",
            file=out,
        )
    trips = result.safety_trips.get("count", 0)
    if trips:
        first = result.safety_trips["first"][0]
        print(
            f"Safety trips: {trips} (first at t={first['time']:.2f} s: {first['reason']})",
            file=out,
        )
    if as_json:
        print(json.dumps(result.to_json()), flush=True)
    else:
        print(summary(result), file=out, flush=True)


def summary(result: RunResult) -> str:
    laps = result.laps
    best = f", best {min(laps):.2f} s" if laps else ""
    return (
        f"{result.completed} laps{best}, {result.distance_m:.1f} m, v_max {result.v_max:.2f} m/s, "
        f"v_avg {result.v_avg:.2f} m/s, ended: {result.ended or 'stopped'}"
    )


COMMAND = Command("sim", "run the simulator with the full driving stack", configure, run)
