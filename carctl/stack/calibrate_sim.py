"""The calibration drive in the fast simulator: ``carctl sim --calibrate --headless``.

The script runs on the car's core with the simulated operator holding the dead-man, in
the open-floor arena by default; the run records the drive and reports what the script
and the true car did, so its limits can be checked against the truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from carctl.config import Config
from carctl.params import ParamStore
from carctl.pipeline.calibration import CalibrationDriver
from carctl.sim.world import World
from carctl.stack.calibrate import watch
from carctl.stack.fast import FastOptions, FastStack

SETTLE_AFTER = 0.5  # s the simulated car stands braked after the script ends
MAX_TIME = 180.0  # s: a simulated drive that has not ended by then is stopped


@dataclass
class SimCalibration:
    """What a simulated calibration drive did: the script's outcome and the truth."""

    outcome: str
    completed: bool
    slides: list[str]
    odometer: float  # m, the script's own count from the wheel speed
    distance: float  # m, the simulated car's true path
    elapsed: float  # s of the script
    v_max: float  # m/s, true top speed
    max_offset: float  # m, farthest the car got from where it started
    crashed: bool
    safety_trips: int
    record: Path | None
    notes: list[str] = field(default_factory=list)


def simulate_calibration(
    world: World, config: Config, store: ParamStore, record: Path | None
) -> SimCalibration:
    """Drive the script in the fast simulator (the simulated operator holds the
    dead-man) until it ends, record it, and report what it did."""
    store.set("general.driver", "calibrate", "calibration")
    driver = CalibrationDriver(config.car)
    stack = FastStack(world, config, store, driver=driver, options=FastOptions(record=record))
    watch(stack.core, driver)
    session = stack.session(
        1_000_000, track_name=world.track.name, max_sim_time=MAX_TIME, watch_progress=False
    )
    x0, y0 = world.state.x, world.state.y
    far = 0.0
    ended_at: float | None = None
    try:
        while not session.done:
            session.step()
            s = world.state
            far = max(far, ((s.x - x0) ** 2 + (s.y - y0) ** 2) ** 0.5)
            if driver.status.finished and ended_at is None:
                ended_at = world.time
            if ended_at is not None and world.time - ended_at >= SETTLE_AFTER:
                break
    finally:
        stack.close()
    st = driver.status
    if not st.finished:
        driver.abort(f"the simulated run ended: {session.ended}")
    return SimCalibration(
        outcome=st.outcome or driver_outcome(driver, session.ended),
        completed=st.completed,
        slides=list(st.slides),
        odometer=st.odometer,
        distance=world.distance,
        elapsed=st.elapsed,
        v_max=world.v_max,
        max_offset=far,
        crashed=world.crash is not None,
        safety_trips=stack.pilot.trips.count,
        record=record,
    )


def driver_outcome(driver: CalibrationDriver, ended: str) -> str:
    return driver.status.outcome or f"the run ended before the script did ({ended})"
