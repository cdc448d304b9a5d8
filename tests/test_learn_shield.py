"""The QL hybrid's speed-up never overrides WF5 where the car is at the tyres' limit or
short of room: there a learned +1 m/s ran the car wide or into the e-stop."""

from __future__ import annotations

from carctl.config import CarConfig
from carctl.messages import DriveRequest, FloatArray, SpeedAdjust
from carctl.params import LiveParams
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.learned.drivers import SHIELDED_LIMITS, QlDriver, decode_action
from carctl.pipeline.wf5 import Wf5Driver
from tests import scangen as g

FASTER = 3  # no steering delta, +1 m/s
assert decode_action(FASTER) == (0.0, 1.0)


def _both(segments: FloatArray, speed: float) -> tuple[DriveRequest, DriveRequest, QlDriver]:
    car = CarConfig()
    ql = QlDriver(car, policy=lambda _features: FASTER)
    ql.known = None  # every scan counts as familiar: the shield alone decides
    scan = g.cast(segments)
    state = VehicleEstimate(speed=speed)
    return Wf5Driver(car).step(scan, LiveParams(), state), ql.step(scan, LiveParams(), state), ql


def test_a_speed_up_stands_down_at_the_steering_bound_in_a_loaded_turn() -> None:
    wf5, ql, driver = _both(g.curve(2.0), 8.0)
    assert wf5.limited_by in SHIELDED_LIMITS or SpeedAdjust.GRIP in wf5.adjusted
    assert ql.speed == wf5.speed and SpeedAdjust.QL not in ql.adjusted
    assert driver.shielded == 1


def test_a_speed_up_applies_where_wf5_is_only_cautious() -> None:
    wf5, ql, driver = _both(g.corridor(), 3.0)
    assert wf5.limited_by not in SHIELDED_LIMITS and SpeedAdjust.GRIP not in wf5.adjusted
    assert ql.speed == wf5.speed + 1.0 and SpeedAdjust.QL in ql.adjusted
    assert driver.shielded == 0
