"""The simulator's ground truth in telemetry frames, so simulated and real runs compare in
one report (the car's own frame plus where the simulated car really was)."""

from __future__ import annotations

import dataclasses

from carctl.sim.world import World
from carctl.telemetry import TelemetryFrame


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
