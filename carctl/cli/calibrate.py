"""``carctl calibrate`` (the car) and ``carctl sim --calibrate``: drive the calibration
script, record it, then fit the simulator to it (``carctl sysid``).

On the car the script drives only while the autonomous dead-man is held; letting go, any
fault or an emergency stop ends it at once (the car brakes in the same tick), and what was
recorded so far is kept. The fit runs after the car is braked and its devices closed: the
car's process loads the simulator's vehicle model only then.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING

from carctl.cli.common import Command, add_common, parse_sets
from carctl.cli.sysid import add_fit_options, fit_recordings
from carctl.config import Config, load_config
from carctl.daemon.logs import configure_logging
from carctl.errors import UsageError
from carctl.params import LiveParams, ParamStore, read_params_file
from carctl.pipeline.calibration import CalibrationDriver, CalibrationStatus
from carctl.record.recorder import check_record_path

if TYPE_CHECKING:
    from carctl.runtime.loops import Runtime

POLL = 0.05  # s between looks at the script's progress
STAND = 0.5  # s the car stands braked after the script before the run stops


def default_recording(config: Config, now: datetime | None = None) -> Path:
    folder = config.record.resolved_dir(config.paths)
    return folder / f"calibration-{(now or datetime.now()):%Y%m%d-%H%M%S}.mcap"


def calibration_store(args: argparse.Namespace, persisted: Path | None) -> ParamStore:
    """The car's parameters (from its file, not written back), ``--params``, ``--set``,
    and the calibration driver."""
    values = LiveParams()
    if persisted is not None and persisted.exists():
        values = read_params_file(persisted, values)
    if getattr(args, "params", None) is not None:
        values = read_params_file(args.params, values)
    store = ParamStore(values)
    changes = parse_sets(getattr(args, "set", []))
    changes["general.driver"] = "calibrate"
    store.update(changes, "calibrate")
    return store


def describe(status: CalibrationStatus) -> list[str]:
    lines = [
        f"Calibration: {status.outcome or 'not finished'} after {status.elapsed:.1f} s, "
        f"{status.odometer:.1f} m"
    ]
    lines += [f"  {s}" for s in status.slides]
    return lines


def add_calibration_options(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    add_fit_options(p)
    p.add_argument("--no-fit", action="store_true", help="record the drive, do not fit it")


def configure(p: argparse.ArgumentParser) -> None:
    add_common(p, log_default="[log] level")
    add_calibration_options(p)


async def drive_car(config: Config, store: ParamStore, record: Path) -> CalibrationStatus:
    """The script on the car until it ends (or Ctrl-C / SIGTERM), recorded to ``record``."""
    from carctl.stack.calibrate import watch
    from carctl.stack.car import CarRun, run_car

    driver = CalibrationDriver(config.car)
    done = asyncio.Event()
    ready: asyncio.Future[Runtime] = asyncio.get_running_loop().create_future()
    car = asyncio.create_task(
        run_car(config, store, CarRun(record=record, driver=driver, stop=done, on_ready=ready))
    )
    try:
        waiting: set[asyncio.Future[object]] = {ready, car}  # type: ignore[arg-type]
        await asyncio.wait(waiting, return_when=asyncio.FIRST_COMPLETED)
        if ready.done():
            watch(ready.result().core, driver)
            s = config.safety
            print(
                f"Hold {s.autonomous_button.upper()} for the calibration drive; letting go "
                "ends it.",
                flush=True,
            )
            await _follow(driver, done, car)
        await car
    finally:
        done.set()
        if not car.done():
            await car
    return driver.status


async def _follow(driver: CalibrationDriver, done: asyncio.Event, car: asyncio.Task[int]) -> None:
    phase = ""
    while not car.done():
        st = driver.status
        if st.phase != phase:
            phase = st.phase
            print(f"  {phase} ({st.elapsed:.1f} s, {st.odometer:.1f} m)", flush=True)
        if st.finished:
            await asyncio.sleep(STAND)
            done.set()
            return
        await asyncio.sleep(POLL)


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    configure_logging(args.log_level or config.log.level, config.log.levels)
    store = calibration_store(args, config.paths.resolved_params_file())
    record = args.record or default_recording(config)
    check_record_path(record)
    status = asyncio.run(drive_car(config, store, record))
    for line in describe(status):
        print(line)
    print(f"Recording: {record}")
    if args.no_fit:
        return 0
    return fit_after(record, config, args)


def fit_after(record: Path, config: Config, args: argparse.Namespace) -> int:
    """Fit the drive just recorded; the fragment and report go beside it by default."""
    if args.out is None:
        args.out = record.with_suffix(".toml")
    if args.report is None:
        args.report = record.with_suffix(".html")
    try:
        fit_recordings([record], config, args)
    except UsageError as exc:
        print(f"carctl: cannot fit the drive: {exc}", file=sys.stderr)
        return 2
    return 0


def simulate(args: argparse.Namespace, config: Config) -> int:
    """``carctl sim --calibrate``: the script in the fast simulator, then the fit."""
    from carctl.cli.common import mu_of
    from carctl.sim.track import load_track
    from carctl.sim.world import World
    from carctl.stack.calibrate_sim import simulate_calibration

    if not args.headless:
        raise UsageError(
            "--calibrate", "", "runs in fast mode: add --headless (on the car: carctl calibrate)"
        )
    store = calibration_store(args, None)
    record = args.record or default_recording(config)
    check_record_path(record)
    track = load_track(args.track or "arena")
    world = World(track, config, mu=mu_of(args, config), seed=args.seed)
    result = simulate_calibration(world, config, store, record)
    limits = store.current.calibration
    print(
        f"Calibration: {result.outcome} after {result.elapsed:.1f} s; the wheels counted "
        f"{result.odometer:.1f} m (limit {limits.calib_max_distance:.0f} m), the car drove "
        f"{result.distance:.1f} m at up to {result.v_max:.2f} m/s (limit "
        f"{limits.calib_max_speed:.2f} m/s), at most {result.max_offset:.1f} m from its start",
        flush=True,
    )
    for line in result.slides:
        print(f"  {line}")
    if result.crashed or result.safety_trips:
        print(f"  crashed: {result.crashed}, safety trips: {result.safety_trips}")
    print(f"Recording: {record}", flush=True)
    if args.no_fit:
        return 0
    return fit_after(record, config, args)


COMMAND = Command(
    "calibrate",
    "drive the calibration script on the car, record it, fit the simulator to it",
    configure,
    run,
)
