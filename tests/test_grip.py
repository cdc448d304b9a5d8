"""The live grip estimate: slides and grip as evidence, its bounds and its rate limits, and
how the car's core hands the adapted friction to the driver without touching the store."""

from __future__ import annotations

import itertools
import math

import pytest

from carctl.config import Config
from carctl.params import GripParams, LiveParams, ParamStore
from carctl.pipeline.grip import G, GripEstimator, understeer_gradient, with_friction

CFG = Config()
DT = 0.025


def _estimator() -> GripEstimator:
    return GripEstimator(CFG.car, CFG.sim.tyres, delay=0.04)


def _drive(
    est: GripEstimator,
    seconds: float,
    *,
    speed: float,
    steering: float,
    yaw_share: float,
    configured: float,
    p: GripParams,
    t0: float = 0.0,
) -> list[tuple[float, float]]:
    """Feed ``seconds`` of scans of a car turning ``yaw_share`` of what the steering asks;
    returns (time, used) per scan."""
    out = []
    n = round(seconds / DT)
    for i in range(n):
        t = t0 + i * DT
        yaw = yaw_share * est.predicted_yaw_rate(speed, steering)
        r = est.update(t, (speed, yaw), steering, configured, p)
        out.append((t, r.used))
    return out


def test_a_slide_lowers_the_friction_at_the_rate_limit_and_not_below_the_floor() -> None:
    est = _estimator()
    p = GripParams(adapt_friction=True, grip_rate_down=0.5, grip_min=0.45)
    _drive(est, 1.0, speed=2.0, steering=0.1, yaw_share=1.0, configured=0.9, p=p)
    assert est.used == pytest.approx(0.9)
    # Turning 40 % less than asked at 4 m/s on a 0.3 rad lock: the front slides at the
    # lateral acceleration it reaches, which is the floor's friction (×g).
    trace = _drive(est, 3.0, speed=4.0, steering=0.3, yaw_share=0.6, configured=0.9, p=p, t0=1.0)
    steps = [b[1] - a[1] for a, b in itertools.pairwise(trace)]
    assert min(steps) >= -0.5 * DT - 1e-12  # never faster than grip_rate_down
    reached = 0.6 * 4.0 * est.predicted_yaw_rate(4.0, 0.3) / G
    assert est.estimate == pytest.approx(max(reached, 0.45), abs=0.02)
    assert trace[-1][1] == pytest.approx(max(reached, 0.45), abs=0.02)
    assert min(u for _, u in trace) >= 0.45  # never below grip_min


def test_the_friction_never_rises_above_the_configured_one_unless_allowed() -> None:
    lateral_09 = 11.0  # m/s²: more than 0.9 g without a slide
    speed = 4.0
    steer = math.atan(lateral_09 / speed**2 * CFG.car.wheelbase)
    for above, cap in ((False, 0.9), (True, 1.2)):
        est = _estimator()
        p = GripParams(
            adapt_friction=True, adapt_friction_above=above, grip_max=1.2, grip_rate_up=0.02
        )
        trace = _drive(est, 60.0, speed=speed, steering=steer, yaw_share=1.0, configured=0.9, p=p)
        assert max(u for _, u in trace) <= cap + 1e-12
        steps = [b[1] - a[1] for a, b in itertools.pairwise(trace)]
        assert max(steps) <= p.grip_rate_up * DT + 1e-12  # rises no faster than allowed
        if above:
            # It proved more than 0.9 g of grip, so the driver gets more, slowly.
            assert trace[-1][1] == pytest.approx(1.2, abs=1e-9)
            assert trace[40][1] < 0.9 + 0.02 * 1.1


def test_without_adapting_the_driver_keeps_the_configured_friction() -> None:
    est = _estimator()
    p = GripParams(adapt_friction=False, estimate_grip=True)
    trace = _drive(est, 2.0, speed=4.0, steering=0.3, yaw_share=0.5, configured=0.9, p=p)
    assert all(u == 0.9 for _, u in trace)
    assert est.estimate is not None and est.estimate < 0.75  # the HUD still sees it


def test_gentle_driving_is_no_evidence_and_the_estimate_recovers_slowly() -> None:
    est = _estimator()
    p = GripParams(adapt_friction=True, grip_rate_up=0.02)
    _drive(est, 2.0, speed=4.0, steering=0.3, yaw_share=0.5, configured=0.9, p=p)
    low = est.used
    assert low is not None and low < 0.8
    for i in range(12):  # the scan matching has nothing while the wheels straighten
        est.update(2.0 + i * DT, None, 0.0, 0.9, p)
    # Straight on: nothing to learn; after the quiet time it creeps back at grip_rate_up.
    trace = _drive(est, 10.0, speed=3.0, steering=0.0, yaw_share=1.0, configured=0.9, p=p, t0=2.3)
    quiet = 10.0 + 0.3 - 3.0  # s of creeping: since the slide, less the quiet time
    assert trace[-1][1] == pytest.approx(min(0.9, low + 0.02 * quiet), abs=0.01)
    assert max(u for _, u in trace) <= 0.9


def test_understeer_gradient_of_the_default_car_is_small_and_positive() -> None:
    k = understeer_gradient(CFG.car, CFG.sim.tyres)
    assert 0.001 < k < 0.01  # rad per m/s²: the default car understeers a little


def test_with_friction_leaves_the_store_alone() -> None:
    store = ParamStore(LiveParams())
    adapted = with_friction(store.current, 0.55)
    assert adapted.general.dynamic_friction == 0.55
    assert store.current.general.dynamic_friction == 0.9
    assert adapted.wall_following == store.current.wall_following


def test_a_yaw_rate_off_the_steering_at_low_lateral_acceleration_is_no_slide() -> None:
    # Straightening out of a turn while accelerating: the yaw rate lags the steering's by
    # half, but at 1.5 m/s² no tyre is near its limit; the estimate must not fall.
    est = _estimator()
    p = GripParams(adapt_friction=True)
    speed = 5.0
    steer = math.atan(4.0 / speed**2 * CFG.car.wheelbase)  # asks for 4 m/s²
    _drive(est, 1.0, speed=speed, steering=steer, yaw_share=0.375, configured=0.9, p=p)
    assert est.used == pytest.approx(0.9)
    assert est.estimate == pytest.approx(0.9)


def test_a_short_slide_moves_the_estimate_most_of_the_way() -> None:
    # A corner's slide lasts a few tenths of a second; on a 0.5 floor a driver told 0.9
    # must come out of the first one planning near 0.5, not 0.8 (it crashes next corner).
    est = _estimator()
    p = GripParams(adapt_friction=True)
    _drive(est, 0.3, speed=4.0, steering=0.3, yaw_share=0.6, configured=0.9, p=p)
    reached = 0.6 * 4.0 * est.predicted_yaw_rate(4.0, 0.3) / G
    assert est.estimate is not None
    assert est.estimate - reached < 0.15 * (0.9 - reached)


def test_after_a_slide_the_friction_creeps_up_by_at_most_the_rate_over_a_lap() -> None:
    # The default grip_rate_up: a 20 s lap without a slide gives back at most 0.3, so a
    # driver that slid at 0.5 is not back near 0.9 by the next lap (it crashed at 0.02/s).
    est = _estimator()
    p = GripParams(adapt_friction=True)
    _drive(est, 2.0, speed=3.0, steering=0.3, yaw_share=0.6, configured=0.9, p=p)
    low = est.used
    assert low is not None and low < 0.6
    trace = _drive(est, 20.0, speed=3.0, steering=0.0, yaw_share=1.0, configured=0.9, p=p, t0=2.0)
    assert trace[-1][1] - low <= p.grip_rate_up * 20.0 + 1e-9
    assert trace[-1][1] - low <= 0.3
    steps = [b[1] - a[1] for a, b in itertools.pairwise(trace)]
    assert max(steps) <= p.grip_rate_up * DT + 1e-12
