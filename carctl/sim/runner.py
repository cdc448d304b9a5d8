"""Fast mode: the controller and the simulated car stepped on one simulated clock.

No sockets and no sleeping, so it runs as fast as the CPU allows and is bit-for-bit
deterministic for a seed. Scans arrive at the LiDAR rate and control ticks at 100 Hz, in
time order, exactly as in real time.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

from carctl.control import CONTROL_DT, Controller
from carctl.messages import DriveRequest, MotorCommand
from carctl.params import ParamStore
from carctl.pipeline.base import Driver, VehicleEstimate
from carctl.sim.laptimer import LapEvent
from carctl.sim.world import World

STUCK_WINDOW_S = 15.0  # a car that gains less than STUCK_PROGRESS_M in this time is stuck
STUCK_PROGRESS_M = 1.0


class Pilot(Protocol):
    """Whatever decides the motor command in the simulator: the stack or an oracle."""

    def on_scan(self, world: World) -> None: ...

    def on_tick(self, world: World, dt: float) -> MotorCommand: ...


class StackPilot:
    """The car's own pipeline and control step, fed by the simulated LiDAR."""

    def __init__(self, driver: Driver, store: ParamStore, controller: Controller) -> None:
        self.driver = driver
        self.store = store
        self.controller = controller
        self.request: DriveRequest | None = None
        self.commanded_speed = 0.0

    def on_scan(self, world: World) -> None:
        params = self.store.current
        est = VehicleEstimate(speed=self.commanded_speed, steering=world.state.steering)
        self.request = self.driver.step(world.scan(), params, est)

    def on_tick(self, world: World, dt: float) -> MotorCommand:
        out = self.controller.tick(self.request, self.store.current.general.dynamic_friction, dt)
        self.commanded_speed = out.speed
        return out.command


def format_lap_time(seconds: float) -> str:
    minutes, rest = divmod(seconds, 60.0)
    return f"{int(minutes)}:{rest:05.2f}"


def lap_line(event: LapEvent, laps: list[float]) -> str:
    avg = sum(laps) / len(laps)
    return f"Lap {event.number}: {format_lap_time(event.lap_time)}, average: {format_lap_time(avg)}"


@dataclass
class RunResult:
    """The headless contract's JSON (DESIGN.md), plus why the run ended."""

    track: str
    driver: str
    laps: list[float] = field(default_factory=list)
    crashes: int = 0
    completed: int = 0
    distance_m: float = 0.0
    v_max: float = 0.0
    v_avg: float = 0.0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    ended: str = ""
    crash: dict[str, float] | None = None

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        for key in ("distance_m", "v_max", "v_avg", "sim_time_s", "wall_time_s"):
            out[key] = round(out[key], 3)
        out["laps"] = [round(x, 3) for x in self.laps]
        return out


def run_fast(
    world: World,
    pilot: Pilot,
    laps: int,
    *,
    track_name: str,
    driver_name: str,
    on_lap: Callable[[str], None] | None = None,
    max_sim_time: float | None = None,
) -> RunResult:
    """Drive until ``laps`` laps are done, the car crashes or gets stuck."""
    wall0 = time.perf_counter()
    scan_dt = 1.0 / world.config.sim.lidar_rate
    next_scan = 0.0
    next_tick = 0.0
    cap = max_sim_time if max_sim_time is not None else 60.0 + laps * world.track.length / 0.5
    progress_t, progress_s = 0.0, 0.0
    s_prev, _ = world.track.progress(world.state.x, world.state.y)
    travelled = 0.0
    ended = "laps"
    eps = 1e-9
    while len(world.timer.laps) < laps:
        now = world.time
        if next_scan <= now + eps:
            pilot.on_scan(world)
            next_scan += scan_dt
        if next_tick <= now + eps:
            world.command(pilot.on_tick(world, CONTROL_DT))
            next_tick += CONTROL_DT
        step = min(next_scan, next_tick) - world.time
        for event in world.advance(max(step, eps)):
            if on_lap is not None:
                on_lap(lap_line(event, world.timer.laps))
        if world.crash is not None:
            ended = "crash"
            break
        if world.time - progress_t >= 1.0:
            s_now, _ = world.track.progress(world.state.x, world.state.y)
            ds = (s_now - s_prev + world.track.length / 2) % world.track.length
            travelled += ds - world.track.length / 2
            s_prev = s_now
            if world.time - progress_s >= STUCK_WINDOW_S:
                if travelled < STUCK_PROGRESS_M:
                    ended = "stuck"
                    break
                travelled, progress_s = 0.0, world.time
            progress_t = world.time
        if world.time >= cap:
            ended = "time limit"
            break
    laps_done = list(world.timer.laps)
    crash = world.crash
    return RunResult(
        track=track_name,
        driver=driver_name,
        laps=laps_done,
        crashes=1 if crash else 0,
        completed=len(laps_done),
        distance_m=world.distance,
        v_max=world.v_max,
        v_avg=world.distance / world.time if world.time > 0 else 0.0,
        sim_time_s=world.time,
        wall_time_s=time.perf_counter() - wall0,
        ended=ended,
        crash=None if crash is None else {k: round(v, 3) for k, v in asdict(crash).items()},
    )


def finite_or_zero(x: float) -> float:
    return x if math.isfinite(x) else 0.0
