"""The ``carctl`` command line (DESIGN.md "Command-line contract").

Exit codes: 0 ok, 2 bad usage or invalid configuration (file, key and reason on stderr),
1 runtime failure.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from datetime import datetime
from pathlib import Path
from typing import Any, TextIO

from carctl.config import Config, load_config
from carctl.control import Controller
from carctl.daemon.logs import LEVELS, configure_logging
from carctl.errors import UsageError
from carctl.learn.cli import add_parser as add_learn_parser
from carctl.params import LiveParams, ParamStore, parse_value, read_params_file
from carctl.pipeline.base import Driver
from carctl.pipeline.registry import DRIVERS, make_driver
from carctl.race.commands import add_parsers as add_map_parsers
from carctl.recording import check_record_path, record_fast_mode
from carctl.replay_cmd import add_parser as add_replay_parser
from carctl.run import cmd_run
from carctl.sim.obstacles import parse_obstacles
from carctl.sim.runner import Referee, RunResult, SimSession, StackPilot, run_session
from carctl.sim.telemetry import TelemetrySink, fast_mode_frame
from carctl.sim.track import load_track
from carctl.sim.world import World


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, help="configuration file (TOML)")
    p.add_argument("--params", type=Path, help="live parameter file (JSON) to start from")
    p.add_argument("--telemetry", type=Path, help="write the telemetry CSV to this file")
    p.add_argument("--record", type=Path, help="record the run into this MCAP file")
    p.add_argument(
        "--log-level",
        choices=LEVELS,
        help="log level (default: [log] level for run, warning for sim)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a live parameter (repeatable), e.g. --set max_speed=6",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="carctl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    sim = sub.add_parser("sim", help="run the simulator with the full driving stack")
    _add_common(sim)
    sim.add_argument("--headless", action="store_true", help="fast mode: stepped clock, no HUD")
    sim.add_argument("--laps", type=int, default=None, help="laps to drive (headless: 10)")
    sim.add_argument("--track", default=None, help="built-in track name or a .json/.csv file")
    sim.add_argument("--driver", choices=sorted(DRIVERS), help="driver (live parameter)")
    sim.add_argument("--mu", type=float, default=None, help="simulated friction coefficient")
    sim.add_argument("--obstacles", default=None, help="boxes: JSON file or auto:N[:SEED]")
    sim.add_argument("--seed", type=int, default=0, help="random seed (noise, placement)")
    sim.add_argument("--json", action="store_true", help="print one JSON result at the end")
    sim.add_argument(
        "--autodrive", action="store_true", help="drive without a dead-man (simulation only)"
    )
    sim.add_argument(
        "--protocol",
        action="store_true",
        help="with --headless: real time through the car's drivers and the fake devices",
    )
    sim.add_argument(
        "--devices-only",
        action="store_true",
        help="only the simulated car and its fake devices, for an outside controller",
    )
    sim.add_argument("--lidar-port", type=int, default=0, help="TCP port of the fake LiDAR")
    sim.add_argument("--map", default=None, help="race driver: a saved map (name or file)")

    run = sub.add_parser("run", help="drive the car: real LiDAR, VESC and gamepad")
    _add_common(run)

    track = sub.add_parser("track", help="track tools")
    tsub = track.add_subparsers(dest="track_command", required=True)
    info = tsub.add_parser("info", help="track figures and the physical lap-time limit")
    info.add_argument("track", help="built-in track name or a .json/.csv file")
    info.add_argument("--config", type=Path, help="configuration file (TOML)")
    info.add_argument("--mu", type=float, default=None, help="friction coefficient")
    info.add_argument("--json", action="store_true", help="JSON output (with the profile)")
    info.add_argument("--raceline", action="store_true", help="also the raceline's lap time")

    report = sub.add_parser("report", help="HTML report of telemetry runs (offline, one file)")
    report.add_argument("runs", nargs="+", type=Path, help="telemetry CSV or seed .dat files")
    report.add_argument("-o", "--output", type=Path, default=Path("report.html"))

    doctor = sub.add_parser("doctor", help="check that the LiDAR, VESC and gamepad answer")
    doctor.add_argument("--config", type=Path, help="configuration file (TOML)")

    svc = sub.add_parser(
        "install-service", help="install the systemd unit, udev rules and /etc/carctl config"
    )
    svc.add_argument("--root", type=Path, default=Path("/"), help="stage under this folder")
    svc.add_argument("--dry-run", action="store_true", help="only say what would change")
    svc.add_argument("--no-enable", action="store_true", help="do not enable at boot")
    svc.add_argument("--start", action="store_true", help="(re)start the service afterwards")

    add_replay_parser(sub)
    add_learn_parser(sub)
    add_map_parsers(sub)

    bench = sub.add_parser("bench", help="latency and throughput benchmarks")
    bench.add_argument("--json", action="store_true", help="JSON output")
    bench.add_argument("--quick", action="store_true", help="fewer repetitions")

    cert = sub.add_parser("cert", help="self-signed TLS certificate and key for the HUD")
    cert.add_argument("--config", type=Path, help="configuration file (TOML)")
    cert.add_argument("--out", type=Path, help="folder for the files (default: data_dir/tls)")
    cert.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="NAME",
        help="host name or IP address the car is reached by (repeatable)",
    )
    cert.add_argument("--days", type=int, default=825, help="validity in days")
    cert.add_argument("--force", action="store_true", help="replace existing files")
    return parser


def build_store(args: argparse.Namespace, persist_to: Path | None = None) -> ParamStore:
    """Defaults, then the persisted file (``persist_to``, the car's), then ``--params``,
    then ``--set``; with ``persist_to`` every later change is written back atomically."""
    values = LiveParams()
    if persist_to is not None and persist_to.exists():
        values = read_params_file(persist_to, values)
    if args.params is not None:
        values = read_params_file(args.params, values)
    store = ParamStore(values, persist_to=persist_to)
    changes: dict[str, Any] = {}
    for item in args.set:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise UsageError("--set", item, "expected NAME=VALUE")
        changes[name.strip()] = parse_value(value.strip())
    if getattr(args, "driver", None):
        changes["general.driver"] = args.driver
    if changes:
        store.update(changes, "--set")
    return store


def _mu(args: argparse.Namespace, config: Config) -> float:
    mu = config.sim.mu if args.mu is None else args.mu
    if not 0.0 < mu <= 2.0:
        raise UsageError("--mu", str(mu), "must be in (0, 2]")
    return float(mu)


def cmd_sim(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    if args.record is not None:
        check_record_path(args.record)
    # Tuning from the HUD in the interactive simulator is kept across runs, like on the
    # car but in a file of its own; headless runs start from the defaults, reproducibly.
    interactive = not (args.headless or args.devices_only) and config.web.enabled
    store = build_store(
        args, persist_to=config.paths.resolved_sim_params_file() if interactive else None
    )
    track = load_track(args.track)
    obstacles = parse_obstacles(args.obstacles, track)
    mu = _mu(args, config)
    laps = args.laps if args.laps is not None else (10 if args.headless else 1000)
    if laps < 1:
        raise UsageError("--laps", str(laps), "must be at least 1")
    world = World(track, config, obstacles, mu=mu, seed=args.seed)
    driver_name = store.current.general.driver
    driver: Driver
    if args.map is not None:
        from carctl.race.commands import loaded_driver

        store.set("general.driver", "race", "--map")
        driver_name = "race"
        driver = loaded_driver(args.map, config)
    else:
        driver = make_driver(driver_name, config.car)
    pilot = StackPilot(driver, store, Controller(config.car))
    if args.lidar_port and not 0 < args.lidar_port < 65536:
        raise UsageError("--lidar-port", str(args.lidar_port), "must be a TCP port (1-65535)")
    referee = Referee(world, laps, track_name=track.name, driver_name=driver_name)
    sink = TelemetrySink(config, args.telemetry, datetime.now()) if args.telemetry else None
    if args.headless and not args.protocol:
        out = sys.stderr if args.json else sys.stdout

        def observe(w: World) -> None:
            if sink is not None and sink.due(w.time):
                sink.sample(fast_mode_frame(w, pilot.output, pilot.request, config))

        session = SimSession(
            world,
            pilot,
            laps,
            track_name=track.name,
            driver_name=driver_name,
            observer=observe if sink else None,
        )
        recorder = (
            record_fast_mode(args.record, config, store, pilot, world) if args.record else None
        )
        try:
            result = run_session(session, lambda line: print(line, file=out, flush=True))
        finally:
            if recorder is not None:
                recorder.close()  # waits for the file's summary
            if sink is not None:  # the last row holds the end of the run (its final lap)
                sink.sample(fast_mode_frame(world, pilot.output, pilot.request, config))
                sink.close()
        _report(result, args.json, out)
        return 0
    hud = interactive
    autodrive = args.autodrive or args.headless
    if not (autodrive or hud or args.devices_only):
        print(
            "carctl sim: [web] enabled = false and no --autodrive: nothing can hold the "
            "dead-man, so the car would stay LOCKED",
            file=sys.stderr,
        )
        return 2
    from carctl.sim.protocol import run_protocol

    out = sys.stderr if args.json else sys.stdout
    if not args.headless:
        what: str = "devices only" if args.devices_only else driver_name
        if hud and not autodrive:
            what += ", drives while the HUD's hold-to-drive is held"
        print(
            f"Simulating {track.name} ({track.length:.1f} m), {what}, mu={mu}; Ctrl-C stops",
            file=out,
            flush=True,
        )
    result = asyncio.run(
        run_protocol(
            world,
            config,
            store,
            referee,
            autodrive=autodrive,  # the simulator holds the dead-man (simulation only)
            devices_only=args.devices_only,
            until_done=args.headless or args.laps is not None,
            lidar_port=args.lidar_port,
            status=not args.headless,
            out=out,
            telemetry=sink,
            hud=hud,
            record=args.record,
        )
    )
    _report(result, args.json, out)
    return 0


def _report(result: RunResult, as_json: bool, out: TextIO) -> None:
    if result.crash:
        c = result.crash
        print(
            f"Crash at t={c['time']:.2f} s, x={c['x']:.2f} y={c['y']:.2f}, {c['speed']:.2f} m/s",
            file=out,
        )
    if as_json:
        print(json.dumps(result.to_json()), flush=True)
    else:
        print(_summary(result), file=out, flush=True)


def _summary(result: RunResult) -> str:
    laps = result.laps
    best = f", best {min(laps):.2f} s" if laps else ""
    return (
        f"{result.completed} laps{best}, {result.distance_m:.1f} m, v_max {result.v_max:.2f} m/s, "
        f"v_avg {result.v_avg:.2f} m/s, ended: {result.ended or 'stopped'}"
    )


def cmd_track_info(args: argparse.Namespace) -> int:
    from carctl.race.commands import raceline_figures, track_for
    from carctl.sim.profile import track_figures

    config = load_config(args.config)
    track = track_for(args.track, config)
    mu = _mu(args, config)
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


def cmd_doctor(args: argparse.Namespace) -> int:
    from carctl.doctor import run_doctor

    config = load_config(args.config)
    return asyncio.run(run_doctor(config, sys.stdout))


def cmd_install_service(args: argparse.Namespace) -> int:
    from carctl.daemon.install import install_service

    plan = install_service(
        root=args.root, dry_run=args.dry_run, enable=not args.no_enable, start=args.start
    )
    for line in plan.lines:
        print(line)
    if args.root == Path("/") and not args.dry_run:
        print("next: sudo -u carctl carctl doctor --config /etc/carctl/config.toml")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from carctl.bench import run_benchmarks

    report = run_benchmarks(quick=args.quick)
    if args.json:
        print(json.dumps(report))
    else:
        from carctl.bench import format_report

        print(format_report(report))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "sim":
            configure_logging(args.log_level or "warning")
            return cmd_sim(args)
        if args.command == "run":
            config = load_config(args.config)
            configure_logging(args.log_level or config.log.level, config.log.levels)
            store = build_store(args, persist_to=config.paths.resolved_params_file())
            if args.record is not None:
                check_record_path(args.record)
            return cmd_run(args, store, config)
        if args.command == "track":
            return cmd_track_info(args)
        if args.command == "bench":
            return cmd_bench(args)
        if args.command == "doctor":
            return cmd_doctor(args)
        if args.command == "install-service":
            return cmd_install_service(args)
        if args.command == "cert":
            from carctl.web.tls import cmd_cert

            return cmd_cert(args.config, args.out, args.host, force=args.force, days=args.days)
        if args.command == "learn":
            from carctl.learn.cli import cmd_learn

            return cmd_learn(args)
        if args.command == "replay":
            from carctl.replay_cmd import cmd_replay

            return cmd_replay(args)
        if args.command == "map":
            from carctl.race.commands import cmd_map

            return cmd_map(args)
        if args.command == "report":
            from carctl.report.cli import cmd_report

            return cmd_report(args.runs, args.output)
    except UsageError as exc:
        print(f"carctl: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a port in use, a device that cannot be opened, a full disk
        print(f"carctl: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    parser.error(f"unknown command {args.command!r}")
    return 2
