"""One simulated run of a parameter set: the car's own stack in fast mode (supervisor and
e-stop included), with the wall clearance measured as it drives.

This is what a Dask worker executes for a trial or a validation; it needs nothing but the
:class:`Scenario` it is handed (tracks travel inside it, so workers on other machines need
no track files).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from carctl.config import Config
from carctl.params import ParamStore
from carctl.sim.track import Track
from carctl.sim.world import World
from carctl.stack.fast import SAFETY_TRIP, FastStack
from carctl.tune.clearance import WallDistance
from carctl.tune.objective import RunOutcome, RunSpec

CLEARANCE_EVERY_S = 0.02
"""Clearance sampled every second control tick: at 10 m/s the car moves 0.2 m between
samples, and the closest approach of a corner lasts longer than that."""


@dataclass(frozen=True)
class Scenario:
    """Everything a worker needs to drive a parameter set: the driver, its fixed parameter
    changes (``--params``/``--set``), the configuration and the tracks by name."""

    driver: str
    config: Config
    tracks: Mapping[str, Track]
    base: Mapping[str, Any]


LapHook = Callable[[RunOutcome], None]
"""Called after each lap with the run so far; may raise to stop the run (pruning, Ctrl-C)."""


def drive(
    scenario: Scenario,
    spec: RunSpec,
    changes: Mapping[str, Any],
    on_lap: LapHook | None = None,
) -> RunOutcome:
    """Drive ``spec.laps`` laps; stops at the first crash or e-stop trip."""
    t0 = time.perf_counter()  # building the world is part of the run's cost
    track = scenario.tracks[spec.track]
    config = scenario.config
    store = ParamStore()
    store.update({**scenario.base, **changes, "general.driver": scenario.driver}, "tune")
    world = World(track, config, mu=spec.mu, seed=spec.seed)
    stack = FastStack(world, config, store)
    session = stack.session(spec.laps, track_name=track.name)
    walls = WallDistance(world.segments, config.car.length / 2, config.car.width / 2)
    out = RunOutcome(spec.track, spec.seed, spec.mu, spec.laps, track_length_m=track.length)
    trips = stack.pilot.trips  # the supervisor's trips, counted after every control tick
    next_check = 0.0
    closest = math.inf
    try:
        while not session.done:
            laps_done = session.step()
            s = world.state
            if world.time >= next_check:
                closest = min(closest, walls.at(s.x, s.y, s.yaw))
                next_check = world.time + CLEARANCE_EVERY_S
            if trips.count:
                session.referee.ended = SAFETY_TRIP
            if laps_done and on_lap is not None:
                _fill(out, world, closest, trips.count, t0)
                on_lap(out)
    finally:
        stack.close()
    _fill(out, world, closest, trips.count, t0)
    out.ended = session.ended
    out.crashed = world.crash is not None
    if trips.count:
        first = stack.finish(session.result()).safety_trips.get("first") or [{}]
        out.trip_reason = str(first[0].get("reason", ""))
    return out


def _fill(out: RunOutcome, world: World, closest: float, trips: int, t0: float) -> None:
    out.laps = list(world.timer.laps)
    out.min_clearance_m = 0.0 if world.crash is not None else closest
    out.trips = trips
    out.distance_m = world.distance
    out.sim_time_s = world.time
    out.wall_time_s = time.perf_counter() - t0
