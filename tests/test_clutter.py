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


def _sim_config(**sim: float) -> Config:
    base = Config()
    return base.model_copy(update={"sim": base.sim.model_copy(update=sim)})


def _world_scans(config: Config, seed: int, n: int) -> np.ndarray:
    """``n`` scans of a world at ``seed``, the car moved along the centreline between them."""
    world = World(load_track("seed"), config, seed=seed)
    scans = []
    for k in range(n):
        p, t = world.track.point_at(1.5 * k)
        world.vehicle.reset(float(p[0]), float(p[1]), float(np.arctan2(t[1], t[0])))
        scans.append(world.scan_ranges())
    return np.array(scans)


def test_world_adds_spurious_returns_at_the_configured_rate() -> None:
    clean = _world_scans(_sim_config(lidar_noise=0.0), 3, 40)
    cluttered = _world_scans(_sim_config(lidar_noise=0.0, lidar_spurious=0.02), 3, 40)
    shorter = cluttered < clean - 1e-9
    # A spurious return, uniform in [0.1, 3] m, shows only where it is shorter than the wall.
    lo, hi = 0.1, 3.0
    reach = np.clip((np.where(np.isfinite(clean), clean, hi) - lo) / (hi - lo), 0.0, 1.0)
    expected = 0.02 * float(reach.mean())
    assert expected > 0.005
    assert abs(float(shorter.mean()) - expected) < 0.25 * expected
    assert float(cluttered[shorter].max()) <= hi
    assert np.array_equal(cluttered[~shorter], clean[~shorter])


def test_world_clutter_is_deterministic_under_the_seed() -> None:
    config = _sim_config(lidar_spurious=0.02, lidar_dropout=0.05)
    a, b = _world_scans(config, 11, 5), _world_scans(config, 11, 5)
    other = _world_scans(config, 12, 5)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, other)
    lost = np.isinf(a) & np.isfinite(_world_scans(_sim_config(lidar_noise=0.0), 11, 5))
    assert 0.03 < float(lost.mean()) < 0.07


def test_default_world_scan_has_no_clutter() -> None:
    assert Config().sim.lidar_spurious == 0.0
    noisy = _world_scans(Config(), 0, 3)
    clean = _world_scans(_sim_config(lidar_noise=0.0), 0, 3)
    finite = np.isfinite(clean)
    assert np.array_equal(np.isfinite(noisy), finite)
    assert float(np.abs(noisy[finite] - clean[finite]).max()) < 0.1
