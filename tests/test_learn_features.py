"""The feature extraction is one function, and training and driving both go through it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from carctl.config import Config
from carctl.learn.collect import LabellingDriver
from carctl.learn.episodes import make_pilot
from carctl.learn.imitation import IMITATION_FEATURES
from carctl.learn.qlearn import QL_FEATURES, meta_for
from carctl.messages import FloatArray, Scan
from carctl.params import LiveParams
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.learned.drivers import ImitationDriver, QlDriver
from carctl.pipeline.learned.features import FeatureSpec, beam_windows, extract
from carctl.pipeline.learned.mlp import Mlp
from carctl.pipeline.wf5 import Wf5Driver
from carctl.runtime.core import OnStep
from carctl.sim.runner import SimSession
from carctl.sim.track import load_track
from carctl.sim.world import World
from tests.scangen import cast, corridor


def test_feature_geometry_and_scaling() -> None:
    scan = cast(corridor(width=2.0))
    spec = FeatureSpec(n_ranges=3, fov_deg=180.0, window=1, range_clip=10.0, speed_scale=10.0)
    f = extract(scan, 4.0, spec)
    assert f.shape == (4,)
    # Straight left and right the walls are 1 m away; straight ahead is beyond the clip.
    assert f[0] == np.float64(f[2])
    assert abs(f[0] - 0.1) < 1e-3 and f[1] == 1.0
    assert f[3] == 0.4
    idx = beam_windows(spec, scan.ranges.shape[0], scan.angle_min, scan.angle_increment)
    assert idx.shape == (3, 3)
    centre_angle = scan.angle_min + scan.angle_increment * idx[1, 1]
    assert abs(centre_angle) < 1e-9
    assert QL_FEATURES.size == 9  # 8 ranges + speed: the network's 9 inputs


def test_placed_beams_see_straight_ahead_and_round_trip() -> None:
    scan = cast(corridor(width=2.0))
    spec = FeatureSpec(
        n_ranges=4,
        fov_deg=0.0,
        window=0,
        range_clip=10.0,
        speed_scale=10.0,
        angles_deg=(-90.0, -3.0, 3.0, 90.0),
    )
    idx = beam_windows(spec, scan.ranges.shape[0], scan.angle_min, scan.angle_increment)
    angles = np.degrees(scan.angle_min + scan.angle_increment * idx[:, 0])
    assert np.allclose(angles, [-90.0, -3.0, 3.0, 90.0], atol=0.13)  # nearest beam, 0.25 deg
    f = extract(scan, 0.0, spec)
    # 3 degrees off the axis of a 2 m corridor the wall is 19 m away: clipped, "far".
    assert f[1] == 1.0 and f[2] == 1.0 and abs(f[0] - 0.1) < 1e-3
    assert FeatureSpec.from_json(spec.to_json()) == spec
    assert "angles_deg" in QL_FEATURES.to_json()
    even = FeatureSpec(n_ranges=3, fov_deg=180.0, window=1, range_clip=10.0, speed_scale=10.0)
    assert "angles_deg" not in even.to_json()  # the files of evenly spread models read as before
    assert FeatureSpec.from_json(even.to_json()) == even


def test_placed_beams_must_match_their_count() -> None:
    with pytest.raises(ValueError, match="2 angles for n_ranges=8"):
        FeatureSpec(n_ranges=8, angles_deg=(0.0, 1.0))


def test_invalid_returns_count_as_far_and_never_leak_nan() -> None:
    scan = cast(corridor(width=2.0))
    ranges = scan.ranges.copy()
    ranges[::7] = np.nan
    ranges[3::11] = np.inf
    bad = Scan(ranges, scan.angle_min, scan.angle_increment, 0.0)
    f = extract(bad, -1.0, QL_FEATURES)
    assert np.all(np.isfinite(f)) and np.all(f >= 0.0) and np.all(f <= 1.0)
    assert f[-1] == 0.0  # reversing counts as standing for the features


def _drive(driver: object, seconds: float, record: list[tuple[Scan, VehicleEstimate]]) -> None:
    config = Config()
    track = load_track(None)
    world = World(track, config, seed=5)
    pilot = make_pilot(driver, config, world)  # type: ignore[arg-type]
    pilot.core.observers.append(OnStep(lambda i, scan, est, out: record.append((scan, est))))
    session = SimSession(
        world, pilot, 1, track_name=track.name, driver_name="x", max_sim_time=seconds
    )
    while not session.done:
        session.step()


def test_imitation_training_features_equal_driving_features() -> None:
    config = Config()
    driving = ImitationDriver(config.car)
    assert driving.spec == IMITATION_FEATURES  # the shipped model says how it was trained
    scale = np.array([config.car.max_steering_angle, 10.0])
    labelling = LabellingDriver(
        Wf5Driver(config.car), IMITATION_FEATURES, scale, None, config.car.max_steering_angle
    )
    seen: list[tuple[Scan, VehicleEstimate]] = []
    _drive(labelling, 3.0, seen)
    assert len(seen) > 100 and len(labelling.features) == len(seen)
    params = LiveParams()
    for (scan, est), trained in zip(seen, labelling.features, strict=True):
        driven = extract(scan, est.speed, driving.spec)
        assert np.array_equal(trained, driven)
        # And the driver's output is exactly the network on those features.
        out = driving.net.forward(driven) * driving._scale
        req = driving.step(scan, params, est)
        limit = config.car.max_steering_angle
        assert req.steering == max(-limit, min(limit, float(out[0])))


def test_ql_training_features_equal_driving_features() -> None:
    config = Config()
    shipped = QlDriver(config.car)
    assert shipped.spec == QL_FEATURES and shipped.meta["features"] == QL_FEATURES.to_json()
    given: list[FloatArray] = []

    def policy(f: FloatArray) -> int:
        given.append(f)
        return 2

    net = Mlp.create([9, 4, 6], np.random.default_rng(0))
    trainer_side = QlDriver(config.car, net=net, meta=meta_for(1), policy=policy)
    seen: list[tuple[Scan, VehicleEstimate]] = []
    _drive(trainer_side, 2.0, seen)
    assert len(given) == len(seen) > 50
    for (scan, est), f in zip(seen, given, strict=True):
        assert np.array_equal(f, extract(scan, est.speed, shipped.spec))
    assert math.isclose(float(given[-1][-1]), seen[-1][1].speed / 10.0)
