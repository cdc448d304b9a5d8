"""Simulator plumbing shared by data collection and Q-learning: worlds, pilots, sectors.

Everything runs in fast mode (stepped clock), so an episode is deterministic for its seed
and as quick as the CPU allows.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

from carctl.config import Config
from carctl.params import ParamStore
from carctl.pipeline.base import Driver
from carctl.sim.laptimer import LapTimer, segment_crosses
from carctl.sim.runner import SimSession
from carctl.sim.track import Gate, Track
from carctl.sim.world import World
from carctl.stack.fast import FastStack, StackPilot


def fast_stack(
    driver: Driver, config: Config, world: World, changes: dict[str, object] | None = None
) -> FastStack:
    """The car's fast-mode stack (supervisor included) around ``driver`` on ``world``; the
    live ``driver`` parameter names it so the step never swaps it for a registry one."""
    store = ParamStore()
    store.update({"general.driver": driver.name, **(changes or {})}, "learn")
    return FastStack(world, config, store, driver=driver)


def make_pilot(
    driver: Driver, config: Config, world: World, changes: dict[str, object] | None = None
) -> StackPilot:
    """The pilot of :func:`fast_stack`, for a :class:`SimSession` stepped by hand."""
    return fast_stack(driver, config, world, changes).pilot


def place(world: World, s: float, lateral: float = 0.0, yaw_offset: float = 0.0) -> None:
    """Put the car at rest at arc length ``s``, ``lateral`` metres left of the centreline."""
    p, t = world.track.point_at(s)
    yaw = math.atan2(float(t[1]), float(t[0]))
    x = float(p[0]) - lateral * math.sin(yaw)
    y = float(p[1]) + lateral * math.cos(yaw)
    world.vehicle.reset(x, y, yaw + yaw_offset)
    world.timer = LapTimer(world.track.gates())
    world.timer.update(x, y, world.time)


@dataclass
class GateClock:
    """Times at which the car crosses the track's gates (start/finish, then checkpoints) in
    order: sector k lasts from crossing k to crossing k + 1."""

    gates: list[Gate]
    next_gate: int = 0
    times: list[float] = field(default_factory=list)
    _last: tuple[float, float, float] | None = None

    def update(self, world: World) -> bool:
        """Call after every advance; True when a gate was crossed just now."""
        s = world.state
        now = (s.x, s.y, world.time)
        prev, self._last = self._last, now
        if prev is None:
            return False
        d, frac = segment_crosses((prev[0], prev[1]), (now[0], now[1]), self.gates[self.next_gate])
        if d <= 0:
            return False
        self.times.append(prev[2] + frac * (now[2] - prev[2]))
        self.next_gate = (self.next_gate + 1) % len(self.gates)
        return True


@dataclass
class Snapshot:
    """The reference run just after gate crossing number ``index``: the whole session, so
    the scan and control schedule continues exactly as it would have."""

    index: int
    session: SimSession
    clock: GateClock


@dataclass
class Reference:
    """WF5's own run on one seed: gate crossing times and snapshots at every crossing."""

    seed: int
    times: list[float]
    snapshots: list[Snapshot]

    def sector_time(self, k: int) -> float:
        return self.times[k + 1] - self.times[k]


def reference_run(
    track: Track, config: Config, driver: Driver, seed: int, laps: int, snapshots: bool = True
) -> Reference:
    """Drive ``laps`` laps with ``driver`` (WF5) and keep what the learner is compared with."""
    world = World(track, config, seed=seed)
    pilot = make_pilot(driver, config, world)
    clock = GateClock(track.gates())
    session = SimSession(world, pilot, laps, track_name=track.name, driver_name=driver.name)
    snaps: list[Snapshot] = []
    n_sectors = laps * len(clock.gates)
    while not session.done:
        session.step()
        if clock.update(world) and snapshots and len(clock.times) <= n_sectors:
            snaps.append(Snapshot(len(clock.times) - 1, *copy.deepcopy((session, clock))))
    if session.ended != "laps":
        raise RuntimeError(f"reference run ended by {session.ended} on seed {seed}")
    return Reference(seed, clock.times, snaps)
