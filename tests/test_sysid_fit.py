"""The identification on constructed data with known answers: segments whose measurements
are the simulator's own rollout with constants drawn at random within ±30 % of the
defaults; the fit, started from the defaults, must find them. Fitted a part at a time
(the straight-line constants from straight segments, the tyres and steering from
circles) so each fit takes seconds; bench/sysid_figures.py fits everything at once from
a whole simulated calibration drive."""

from __future__ import annotations

import math

import numpy as np
import pytest

from carctl.config import Config
from carctl.sysid.fit import MIN_AT_LIMIT, FitOptions, fit
from carctl.sysid.model import PARAMS, configs, current_values
from tests.sysid_data import MOUNT_X, constructed

CFG = Config()
DEFAULTS = current_values(CFG.car, CFG.sim)
LONGITUDINAL = (
    "motor_accel_max",
    "drag",
    "rolling_resistance",
    "brake_decel_per_amp",
    "speed_loop_gain",
    "speed_to_erpm_gain",
)


def draw(rng: np.random.Generator) -> dict[str, float]:
    """Every constant within ±30 % of its default (the servo centre: a steering offset
    within ±0.05 rad)."""
    out = {}
    for p in PARAMS:
        if p.name == "servo_center":
            out[p.name] = DEFAULTS[p.name] + CFG.car.servo_gain * rng.uniform(-0.05, 0.05)
        else:
            out[p.name] = DEFAULTS[p.name] * rng.uniform(0.7, 1.3)
    return out


def _check(truth: dict[str, float], got: dict[str, float], names: tuple[str, ...]) -> None:
    for name in names:
        t, g = truth[name], got[name]
        if name == "mu":
            assert abs(g - t) <= 0.03, (name, t, g)
        elif name == "servo_center":
            assert abs(g - t) / abs(CFG.car.servo_gain) <= 0.005, (name, t, g)  # rad
        else:
            assert abs(g - t) <= 0.05 * abs(t), (name, t, g)


@pytest.mark.parametrize("seed", [11])
def test_straight_line_constants_drawn_at_random_are_found(seed: int) -> None:
    truth = draw(np.random.default_rng(seed))
    segments = constructed(CFG.car, CFG.sim, truth)[:3]  # throttle, brakes, speed steps
    # The tyres and steering are not what these segments show: known, at their truth.
    car, sim = configs(CFG.car, CFG.sim, {k: v for k, v in truth.items() if k not in LONGITUDINAL})
    r = fit(segments, car, sim, MOUNT_X, FitOptions(max_nfev=40, free=LONGITUDINAL))
    _check(truth, r.values, LONGITUDINAL)
    assert r.search == []  # the delay is not fitted: nothing to search
    for name in LONGITUDINAL:
        assert r.identified[name] and 0.0 < r.sigma[name] < 0.05 * abs(truth[name])


STEERING = ("servo_rate", "servo_center", "actuation_delay")
TYRES = ("mu", "cornering_stiffness_front", "cornering_stiffness_rear")


@pytest.mark.parametrize("seed", [21])
def test_steering_constants_drawn_at_random_are_found(seed: int) -> None:
    truth = draw(np.random.default_rng(seed))
    every = constructed(CFG.car, CFG.sim, truth)
    segments = [every[3], every[4]]  # circles below the limit with a steering step
    known = {k: v for k, v in truth.items() if k not in STEERING}
    car, sim = configs(CFG.car, CFG.sim, known)
    r = fit(segments, car, sim, MOUNT_X, FitOptions(max_nfev=30, free=STEERING))
    _check(truth, r.values, STEERING)
    assert r.residual_rms["position_m"] < 0.005


def test_the_start_search_escapes_the_minimum_a_single_start_falls_into() -> None:
    """The steering and the front tyres fitted together from the defaults on two circles
    with steering steps: one start from the configuration ends in a local minimum (a
    servo 39 % fast, a delay 16 % long: the one makes up for the other), converged
    there. The search holds the delay on its grid first, then frees it: it finds the
    truth."""
    truth = draw(np.random.default_rng(21))
    every = constructed(CFG.car, CFG.sim, truth)
    segments = [every[4], every[5]]
    names = STEERING + TYRES
    car, sim = configs(CFG.car, CFG.sim, {k: v for k, v in truth.items() if k not in names})
    single = fit(segments, car, sim, MOUNT_X, FitOptions(max_nfev=100, free=names, delay_grid=()))
    assert single.converged and single.search == []
    assert single.values["servo_rate"] > 1.2 * truth["servo_rate"]
    assert single.values["actuation_delay"] > 1.1 * truth["actuation_delay"]
    searched = fit(segments, car, sim, MOUNT_X, FitOptions(max_nfev=60, free=names))
    _check(truth, searched.values, names)
    for name in ("servo_rate", "actuation_delay"):
        assert abs(searched.values[name] - truth[name]) <= 0.01 * truth[name], name
    assert searched.cost < 1e-3 * single.cost
    grid = FitOptions().delay_grid
    assert [d for d, _ in searched.search] == pytest.approx(
        [DEFAULTS["actuation_delay"] * f for f in grid]
    )
    assert any("start search over the delay" in n for n in searched.notes)


@pytest.mark.parametrize("seed", [21])
def test_tyre_constants_drawn_at_random_are_found(seed: int) -> None:
    truth = draw(np.random.default_rng(seed))
    every = constructed(CFG.car, CFG.sim, truth)
    # Circles below, at and beyond the front's limit, and one to the right. The rear's
    # grip shows only when the rear slides, which these short circles need not make it
    # do (the calibration drive brakes in the turn for it): known here, with the rest.
    segments = [every[3], every[5], every[7]]
    known = {k: v for k, v in truth.items() if k not in TYRES}
    car, sim = configs(CFG.car, CFG.sim, known)
    r = fit(segments, car, sim, MOUNT_X, FitOptions(max_nfev=30, free=TYRES))
    _check(truth, r.values, TYRES)
    assert all(math.isfinite(r.sigma[n]) for n in TYRES)


def test_a_constant_the_data_does_not_show_is_kept_and_said_so() -> None:
    truth = dict(DEFAULTS)
    segments = constructed(CFG.car, CFG.sim, truth)[2:3]  # speed steps only, no brake
    r = fit(
        segments, CFG.car, CFG.sim, MOUNT_X, FitOptions(max_nfev=15, free=("brake_decel_per_amp",))
    )
    assert not r.identified["brake_decel_per_amp"]
    assert r.values["brake_decel_per_amp"] == DEFAULTS["brake_decel_per_amp"]
    assert any("brake deceleration" in n for n in r.notes)


def test_an_unknown_constant_is_refused() -> None:
    segments = constructed(CFG.car, CFG.sim, dict(DEFAULTS))[:1]
    with pytest.raises(ValueError, match="not a fitted constant: grip"):
        fit(segments, CFG.car, CFG.sim, MOUNT_X, FitOptions(free=("grip",)))


def _slippery() -> dict[str, float]:
    return {**DEFAULTS, "mu": 0.75, "rear_grip": 1.2}


def test_friction_no_tyre_reached_is_not_identified_and_kept() -> None:
    """Circles well below the limit: the tyres' friction hardly changes the motion, so
    neither axle's may be reported as found, whatever σ the fit computes."""
    segments = constructed(CFG.car, CFG.sim, _slippery())[3:4]  # 2 m/s, 0.4 g
    r = fit(segments, CFG.car, CFG.sim, MOUNT_X, FitOptions(max_nfev=15, free=("mu", "rear_grip")))
    assert max(r.at_limit) < MIN_AT_LIMIT
    assert not r.identified["mu"] and not r.identified["rear_grip"]
    assert r.values["mu"] == DEFAULTS["mu"] and r.values["rear_grip"] == DEFAULTS["rear_grip"]
    assert any("front tyres were at their limit" in n for n in r.notes)
    assert any("rear tyres" in n for n in r.notes)


def test_a_front_slide_shows_the_front_friction_but_not_the_rear() -> None:
    truth = _slippery()
    every = constructed(CFG.car, CFG.sim, truth)
    segments = [every[4], every[7]]  # past the front's limit both ways; the rear holds
    r = fit(segments, CFG.car, CFG.sim, MOUNT_X, FitOptions(max_nfev=25, free=("mu", "rear_grip")))
    assert r.at_limit[0] > 1.0 and r.at_limit[1] == 0.0
    assert r.identified["mu"] and abs(r.values["mu"] - truth["mu"]) <= 0.03
    assert not r.identified["rear_grip"] and r.values["rear_grip"] == DEFAULTS["rear_grip"]
