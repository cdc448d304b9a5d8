"""A driver racing a clean track must never trip the emergency stop.

The stop is the car's last line, so a trip on a clean lap is a false alarm that costs
seconds (it holds for ``estop_hold``). Fast mode runs the car's own supervisor, e-stop
included, on every control tick, so these laps are judged by the code that brakes the car.
"""

from __future__ import annotations

import math

import pytest

from carctl.config import Config
from carctl.params import ParamStore
from carctl.pipeline.step import StepOutcome
from carctl.safety.status import ControlStatus
from carctl.sim.obstacles import Box
from carctl.sim.track import load_track
from carctl.sim.world import World
from carctl.stack.fast import FastStack

CFG = Config()


class Judged:
    """Counts the ticks at which the supervisor's stop judged the car at speed."""

    def __init__(self, stack: FastStack) -> None:
        self.stack = stack
        self.at_speed = 0

    def on_step(self, step: int, scan: object, est: object, outcome: StepOutcome) -> None:
        pass

    def on_tick(self, pad: object, vesc: object, status: ControlStatus) -> None:
        estop = self.stack.core.supervisor.estop
        if self.stack.world.state.vx >= CFG.safety.estop_min_speed:
            assert estop.state == "clear", status.reason
            self.at_speed += 1 if math.isfinite(estop.nearest) else 0


@pytest.mark.parametrize("driver", ["wf5", "wf2"])
def test_a_clean_lap_never_trips_the_emergency_stop(driver: str) -> None:
    assert CFG.safety.emergency_stop  # on by default, as on the car
    store = ParamStore()
    store.set("general.driver", driver)
    stack = FastStack(World(load_track("seed"), CFG, seed=0), CFG, store)
    judged = Judged(stack)
    stack.core.observers.append(judged)  # type: ignore[arg-type]
    result = stack.run(1, track_name="seed")
    assert result.completed == 1 and result.crashes == 0
    assert result.safety_trips == {"count": 0, "first": []}
    assert judged.at_speed > 500  # the stop looked ahead at speed all lap


def test_a_blocked_track_trips_it_and_the_run_reports_where() -> None:
    """A wall of boxes across the track 6 m ahead (WF5 passes single boxes on its own):
    the supervisor's stop brakes before it, and ``safety_trips`` says when, where, why."""
    track = load_track("seed")
    start = World(track, CFG, seed=0).state
    s0, _ = track.progress(start.x, start.y)
    p, t = track.point_at(s0 + 6.0)
    box = Box(float(p[0]), float(p[1]), 0.3, 2.5, math.atan2(float(t[1]), float(t[0])))
    world = World(track, CFG, obstacles=[box], seed=0)
    result = FastStack(world, CFG, ParamStore()).run(1, track_name="seed", max_sim_time=8.0)
    assert result.crashes == 0 and result.completed == 0
    trips = result.safety_trips
    assert trips["count"] >= 1
    first = trips["first"][0]
    assert first["kind"] == "estop" and first["reason"].startswith("STOP (object")
    # On the car's way to the box, before it, while still moving.
    assert 0.3 < math.hypot(first["x"] - box.x, first["y"] - box.y) < 2.0
    assert first["time"] < 3.0 and first["speed"] > CFG.safety.estop_min_speed
