"""A driver racing a clean track must never trip the emergency stop.

The stop is the car's last line, so a trip on a clean lap is a false alarm that costs
seconds (it holds for ``estop_hold``) — and in real time it came and went with the
host's timing. Fast mode replays the control tick's view of it: the newest scan against
the request made from the scan before, as the 100 Hz tick sees them between two scans.
"""

from __future__ import annotations

import math

import pytest

from carctl.config import Config
from carctl.control import Controller
from carctl.params import ParamStore
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.registry import make_driver
from carctl.safety.estop import EmergencyStop, stopping_distance
from carctl.sim.runner import SimSession, StackPilot, run_session
from carctl.sim.track import load_track
from carctl.sim.world import World

CFG = Config()
SAFETY = CFG.safety.model_copy(update={"emergency_stop": True})


class AuditedPilot(StackPilot):
    """The stack's pilot, with the emergency stop's verdict taken on every scan."""

    def __init__(self, driver: str, store: ParamStore) -> None:
        super().__init__(make_driver(driver, CFG.car), store, Controller(CFG.car))
        self.estop = EmergencyStop(SAFETY, CFG.car, CFG.lidar.mount_x)
        self.trips: list[tuple[float, float]] = []
        self.closest = math.inf

    def on_scan(self, world: World) -> None:
        params = self.store.current
        scan = world.scan()
        old = self.request
        if old is not None:
            mu = params.general.dynamic_friction
            # As the supervisor takes it: the faster of command and wheel speed, but no
            # faster than the driver now asks for.
            speed = min(max(self.output.speed, world.state.vx), max(old.speed, 0.0))
            if speed >= SAFETY.estop_min_speed:
                was = self.estop.active
                if self.estop.update(scan, speed, mu, world.time, old.steering) and not was:
                    self.trips.append((world.time, speed))
                slack = self.estop.nearest - stopping_distance(speed, mu, SAFETY.estop_margin)
                self.closest = min(self.closest, slack)
        est = VehicleEstimate(speed=self.output.speed, steering=self.output.steering)
        self.request = self.driver.step(scan, params, est)


@pytest.mark.parametrize("driver", ["wf5", "wf2"])
def test_a_clean_lap_never_trips_the_emergency_stop(driver: str) -> None:
    store = ParamStore()
    store.set("general.driver", driver)
    pilot = AuditedPilot(driver, store)
    world = World(load_track("seed"), CFG, seed=0)
    result = run_session(SimSession(world, pilot, 1, track_name="seed", driver_name=driver))
    assert result.completed == 1 and result.crashes == 0
    assert pilot.trips == []
    assert math.isfinite(pilot.closest)  # the stop was really consulted at speed
