"""The acceleration controller's ramp at 100 Hz.

Described in docs/algorithms.md#acceleration-controller-and-control-step."""

from __future__ import annotations

import itertools
import math

from carctl.pipeline.accel import AccelerationController, G


def test_ramp_up_is_mu_g_per_second() -> None:
    ctl = AccelerationController()
    mu, dt = 0.5, 0.01
    speeds = [ctl.step(10.0, mu, dt) for _ in range(100)]
    step = mu * G * dt
    assert math.isclose(speeds[0], step)
    assert all(math.isclose(b - a, step) for a, b in itertools.pairwise(speeds))
    assert math.isclose(speeds[-1], mu * G)  # 1 s at 4.905 m/s²


def test_ramp_stops_at_the_request_without_overshoot() -> None:
    ctl = AccelerationController()
    for _ in range(1000):
        v = ctl.step(3.0, 0.9, 0.01)
    assert v == 3.0


def test_braking_ramps_down_symmetrically() -> None:
    ctl = AccelerationController(speed=5.0)
    v = ctl.step(0.0, 1.0, 0.01)
    assert math.isclose(v, 5.0 - G * 0.01)
    for _ in range(100):
        v = ctl.step(0.0, 1.0, 0.01)
    assert v == 0.0


def test_small_changes_pass_at_once() -> None:
    ctl = AccelerationController(speed=2.0)
    assert ctl.step(2.05, 0.9, 0.01) == 2.05


def test_zero_friction_or_time_holds_speed_and_reset_works() -> None:
    ctl = AccelerationController(speed=1.0)
    assert ctl.step(5.0, 0.0, 0.01) == 1.0
    assert ctl.step(5.0, 0.9, 0.0) == 1.0
    assert ctl.step(5.0, -1.0, 0.01) == 1.0
    ctl.reset()
    assert ctl.speed == 0.0
