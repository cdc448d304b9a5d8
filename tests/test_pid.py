"""The steering PID: terms, anti-windup and robustness to odd time steps."""

from __future__ import annotations

import math

from carctl.pipeline.pid import Pid


def test_proportional_only_on_first_step() -> None:
    pid = Pid()
    assert pid.step(0.5, 0.0, 2.0, 1.0, 1.0, 10.0) == 1.0  # no dt yet: no I, no D


def test_integral_and_derivative() -> None:
    pid = Pid()
    pid.step(0.0, 0.0, 1.0, 1.0, 1.0, 10.0)
    out = pid.step(1.0, 0.1, 1.0, 1.0, 1.0, 10.0)
    # P = 1, I = 1 * 0.1, D = (1 - 0) / 0.1 = 10
    assert math.isclose(out, 1.0 + 0.1 + 10.0)


def test_anti_windup_clamps_the_integral() -> None:
    pid = Pid()
    t = 0.0
    for _ in range(400):  # 10 s of a constant error of 1
        pid.step(1.0, t, 0.0, 1.0, 0.0, 0.2)
        t += 0.025
    assert math.isclose(pid.integral, 0.2)
    out = pid.step(1.0, t, 0.0, 1.0, 0.0, 0.2)
    assert math.isclose(out, 0.2)
    # Once the error turns, the output follows at once instead of unwinding 10 s.
    for _ in range(10):
        t += 0.025
        out = pid.step(-1.0, t, 0.0, 1.0, 0.0, 0.2)
    assert out < 0.0


def test_negative_windup_side_is_clamped_too() -> None:
    pid = Pid()
    for k in range(200):
        pid.step(-2.0, k * 0.025, 0.0, 1.0, 0.0, 0.5)
    assert math.isclose(pid.integral, -0.5)


def test_clock_jump_and_nan_do_not_poison_the_state() -> None:
    pid = Pid()
    pid.step(1.0, 0.0, 1.0, 1.0, 1.0, 1.0)
    out = pid.step(1.0, 100.0, 1.0, 1.0, 1.0, 1.0)  # long pause: treated as dt = 0
    assert out == 1.0
    assert math.isfinite(pid.step(math.nan, 100.025, 1.0, 1.0, 1.0, 1.0))
    pid.reset()
    assert pid.integral == 0.0
