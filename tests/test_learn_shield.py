"""The QL hybrid's speed-up never overrides WF5 where the car is at the tyres' limit or
short of room: there a learned +1 m/s ran the car wide or into the e-stop."""

from __future__ import annotations

import pytest

from carctl.config import CarConfig
from carctl.messages import DriveRequest, FloatArray, Scan, SpeedAdjust, SpeedLimit
from carctl.params import LiveParams
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.learned.drivers import (
    SHIELDED_LIMITS,
    UNCORRECTED,
    QlDriver,
    decode_action,
)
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


class _Backing:
    """A base driver whose every request is one of WF5's own manoeuvres."""

    name = "wf5"

    def __init__(self, limited_by: SpeedLimit, speed: float) -> None:
        self.request = DriveRequest(speed, 0.52, 1.0, speed, limited_by)

    def reset(self) -> None:
        """It keeps no state between scans: nothing to forget."""

    def step(self, scan: Scan, params: LiveParams, state: VehicleEstimate) -> DriveRequest:
        return self.request


@pytest.mark.parametrize(
    ("limited_by", "speed"),
    [(SpeedLimit.RECOVERY, -0.5), (SpeedLimit.STUCK, 0.0), (SpeedLimit.NO_WALLS, 0.0)],
)
def test_a_back_off_or_a_stand_goes_out_uncorrected(limited_by: SpeedLimit, speed: float) -> None:
    """+1 m/s on a back-off would drive the car forward into the block it is backing off,
    and a steering delta would leave the path WF5 checked clear."""
    assert limited_by in UNCORRECTED
    ql = QlDriver(CarConfig(), policy=lambda _features: 5)  # +0.15 rad and +1 m/s
    ql.known = None
    ql.base = _Backing(limited_by, speed)  # type: ignore[assignment]
    out = ql.step(g.cast(g.corridor()), LiveParams(), VehicleEstimate(speed=0.0))
    assert out is ql.base.request
