"""Telemetry from simulated runs: the same frames, statistics and CSV as on the car, plus
the simulator's ground truth, so simulated and real runs compare in one report."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from datetime import datetime
from pathlib import Path

from carctl.clock import Clock
from carctl.config import Config
from carctl.control import ControlOutput
from carctl.messages import DriveRequest
from carctl.runtime import driver_limit
from carctl.sim.world import World
from carctl.telemetry import CsvLog, TelemetryFrame, TelemetryRow, TelemetryStats


def with_sim_truth(frame: TelemetryFrame, world: World) -> TelemetryFrame:
    """Add the simulator's ground truth and the referee's laps to a frame."""
    s = world.state
    laps = world.timer.laps
    return dataclasses.replace(
        frame,
        lap=len(laps),
        lap_time=laps[-1] if laps else None,
        sim_x=s.x,
        sim_y=s.y,
        sim_heading=s.yaw,
        sim_speed=s.speed,
    )


def fast_mode_frame(
    world: World, output: ControlOutput, request: DriveRequest | None, config: Config
) -> TelemetryFrame:
    """A frame in fast mode, where the stack's commands are read directly (no VESC)."""
    frame = TelemetryFrame(
        time=world.time,
        speed=output.speed,
        max_speed=driver_limit(request),
        steering=output.steering,
        erpm=world.state.vx * config.car.speed_to_erpm_gain,
        drive_mode="AUTONOMOUS",
        safety="autodrive",
        speed_measured=world.state.vx,
    )
    return with_sim_truth(frame, world)


class TelemetrySink:
    """Statistics and CSV for one run, sampled every ``[telemetry] interval``."""

    def __init__(self, config: Config, path: Path | None, start: datetime) -> None:
        self.interval = config.telemetry.interval
        self.stats = TelemetryStats.for_config(config)
        self._now = 0.0
        self.log = CsvLog.for_config(config, start, path=path, clock=lambda: self._now)
        self.last: TelemetryRow | None = None
        self._next = -math.inf

    def due(self, now: float) -> bool:
        return now + 1e-9 >= self._next

    def sample(self, frame: TelemetryFrame) -> TelemetryRow:
        self._now = frame.time
        if frame.time >= self._next + self.interval:  # the first sample, or after a stall
            self._next = frame.time + self.interval
        else:
            self._next += self.interval
        row = self.stats.update(frame)
        self.log.write(row)
        self.last = row
        return row

    def close(self) -> None:
        self.log.close()


async def sample_forever(
    sink: TelemetrySink, frame: Callable[[], TelemetryFrame], clock: Clock
) -> None:
    """A row every ``sink.interval`` on ``clock`` until cancelled (real-time runs)."""
    while True:
        sink.sample(frame())
        await clock.sleep(sink.interval)
