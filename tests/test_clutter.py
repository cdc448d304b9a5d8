from __future__ import annotations

import math

import numpy as np
import pytest

from carctl.config import Config
from carctl.sim.clutter import Clutter, ReflectiveSection
from carctl.sim.track import load_track
from carctl.sim.world import World

ANGLES = np.radians(np.linspace(-135.0, 135.0, 1081))


def _ranges(value: float = 5.0) -> np.ndarray:
    return np.full(ANGLES.shape[0], value)


def test_no_clutter_is_identity() -> None:
    r = _ranges()
    out = Clutter(np.random.default_rng(0)).apply(r, ANGLES, (0.0, 0.0, 0.0))
    assert np.array_equal(out, r) and out is not r


def test_spurious_returns_are_short_and_about_the_share() -> None:
    out = Clutter(np.random.default_rng(1), spurious=0.1).apply(_ranges(), ANGLES, (0.0, 0.0, 0.0))
    short = out < 5.0
    assert 60 < int(short.sum()) < 160
    assert float(out[short].min()) >= 0.1 and float(out[short].max()) <= 3.0


def test_spurious_returns_never_lengthen_a_beam() -> None:
    r = _ranges(0.5)
    out = Clutter(np.random.default_rng(1), spurious=1.0).apply(r, ANGLES, (0.0, 0.0, 0.0))
    assert (out <= 0.5).all()


def test_dropouts_are_inf() -> None:
    out = Clutter(np.random.default_rng(2), dropout=0.05).apply(_ranges(), ANGLES, (0.0, 0.0, 0.0))
    lost = np.isinf(out)
    assert 25 < int(lost.sum()) < 85
    assert np.array_equal(out[~lost], _ranges()[~lost])


def test_reflective_section_returns_long_ranges_only_where_it_is() -> None:
    # Sensor at (1, 2) facing +y (yaw 90 deg): a wall 5 m ahead spans beam angles ~ +-11 deg
    # for the section x in [0, 2] at y = 7.
    section = ReflectiveSection(0.0, 7.0, 2.0, 7.0, extra_min=2.0, extra_max=4.0)
    yaw = math.pi / 2.0
    ranges = 5.0 / np.maximum(np.cos(ANGLES), 1e-9)  # the line y = 7 in the sensor frame
    ranges[np.abs(ANGLES) > 1.2] = np.inf
    out = Clutter(np.random.default_rng(3), reflective=[section]).apply(
        ranges, ANGLES, (1.0, 2.0, yaw)
    )
    hit_x = 1.0 + ranges * np.cos(ANGLES + yaw)
    on = np.isfinite(ranges) & (np.abs(hit_x - 1.0) <= 1.0 - 1e-6)
    assert on.sum() > 20
    longer = out[on] - ranges[on]
    assert (longer >= 2.0).all() and (longer <= 4.0).all()
    off = np.isfinite(ranges) & (np.abs(hit_x - 1.0) > 1.2)
    assert np.array_equal(out[off], ranges[off])


def test_reflection_beyond_range_max_is_lost() -> None:
    section = ReflectiveSection(4.0, -10.0, 4.0, 10.0, extra_min=50.0, extra_max=60.0)
    r = 4.0 / np.maximum(np.cos(ANGLES), 1e-9)
    r[np.abs(ANGLES) > 1.0] = np.inf
    out = Clutter(np.random.default_rng(4), reflective=[section]).apply(r, ANGLES, (0.0, 0.0, 0.0))
    assert np.isinf(out[np.abs(ANGLES) < 0.5]).all()


def test_same_seed_same_clutter_on_a_simulator_scan() -> None:
    world = World(load_track("seed"), Config())
    scan = world.scan()
    pose = world.lidar_pose()

    def clutter(seed: int) -> np.ndarray:
        c = Clutter(np.random.default_rng(seed), spurious=0.02, dropout=0.05)
        return c.apply(scan.ranges, scan.angles, pose)

    a, b, other = clutter(5), clutter(5), clutter(6)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, other)
    assert a.shape == scan.ranges.shape


@pytest.mark.parametrize(
    "kwargs", [{"spurious": -0.1}, {"dropout": 1.5}, {"spurious_range": (2.0, 1.0)}]
)
def test_invalid_shares_are_refused(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        Clutter(np.random.default_rng(0), **kwargs)  # type: ignore[arg-type]
