"""Hairpins: the constructed tracks, the wall split round a divider's end, and WF5 lapping
hairpins of 0.4–1.0 m centre radius cleanly in fast mode with the supervisor in the loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from carctl.config import Config
from carctl.messages import Scan
from carctl.params import ParamStore
from carctl.pipeline import geometry as geo
from carctl.pipeline.points import scan_to_points
from carctl.pipeline.walls import split_walls
from carctl.sim.hairpin import HairpinSpec, hairpin_centerline, parse_hairpin
from carctl.sim.track import TrackError, load_track
from carctl.sim.world import World
from carctl.stack.fast import FastStack

CFG = Config()


def test_the_centre_line_has_the_hairpin_radius_and_closes() -> None:
    spec = HairpinSpec(0.5)
    c = hairpin_centerline(spec)
    assert math.dist(c[0], c[-1]) < 0.06  # closed: the last point is one sample short
    kappa = geo.curvature(geo.resample_loop(c, 0.05))
    assert 1.0 / float(np.max(kappa)) == pytest.approx(0.5, rel=0.1)
    track = load_track("hairpin:0.5")
    assert float(np.median(track.width)) == pytest.approx(2.2, abs=0.05)
    # tighter than the car turns: the point of the construction
    turning = CFG.car.wheelbase / math.tan(CFG.car.max_steering_angle)
    assert turning > 0.5


@pytest.mark.parametrize(
    ("spec", "why"),
    [
        ("hairpin:", "numbers"),
        ("hairpin:x", "numbers"),
        ("hairpin:0.5:2.2:0.3:10:1", "expected"),
        ("hairpin:nan", "finite"),
        ("hairpin:2.0", "radius"),
        ("hairpin:0.5:9", "width"),
    ],
)
def test_a_bad_hairpin_is_refused_with_the_reason(spec: str, why: str) -> None:
    with pytest.raises(TrackError, match=why):
        load_track(spec)
    assert parse_hairpin("hairpin:0.4:2.0:0.2:6") == HairpinSpec(0.4, 2.0, 0.2, 6.0)


@pytest.mark.parametrize(
    ("spec", "pose"),
    [
        ("hairpin:0.6", (-0.21, -0.47, 1.28)),  # after the U round the round end
        ("hairpin:0.4:2.2:0.05:20", (-0.06, -0.35, 1.54)),  # the same, heading up the leg
        ("hairpin:0.4:2.2:0.05:20", (-2.42, 19.85, -1.73)),  # out of the 0.4 m hairpin
    ],
)
def test_the_split_ignores_the_edge_seen_round_a_divider_end(
    spec: str, pose: tuple[float, float, float]
) -> None:
    """Where WF5 steered into the divider: just past the divider's end the far leg's wall
    shows beyond it. The left wall must be the divider along the car, not that far wall."""
    world = World(load_track(spec), CFG, seed=0)
    geometry = world.lidar.geometry
    ranges = world.lidar.cast(*pose)
    scan = Scan(ranges, geometry.angle_min, geometry.angle_increment, 0.0)
    walls = split_walls(scan_to_points(scan, 240.0, 30.0), 200.0)
    assert float(walls.left_x.max()) > 5.0  # the divider's face, far ahead
    assert float(np.hypot(walls.left_x, walls.left_y).min()) < 1.5  # and beside the car


@pytest.mark.parametrize("spec", ["0.4", "0.6", "0.8", "1.0", "0.4:2.2:0.05:20"])
def test_wf5_laps_a_hairpin_cleanly(spec: str) -> None:
    """Fast mode, the car's own supervisor and e-stop on every tick: no crash, no trip.
    Centre radius 0.4–1.0 m; the last one with 20 m legs, so the car arrives faster."""
    track = load_track(f"hairpin:{spec}")
    store = ParamStore()
    store.set("general.driver", "wf5")
    result = FastStack(World(track, CFG, seed=0), CFG, store).run(2, track_name=track.name)
    assert result.completed == 2 and result.crashes == 0, result.to_json()
    assert result.safety_trips["count"] == 0, result.safety_trips
