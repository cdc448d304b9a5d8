"""WF5 on a LiDAR with spurious beams: with ``drop_lone_returns`` it ignores returns no
neighbouring beam agrees with, and laps where it otherwise drove for a wall that is not
there and stood stuck before the e-stop."""

from __future__ import annotations

import math

import numpy as np

from carctl.config import Config
from carctl.messages import Scan
from carctl.params import ParamStore
from carctl.pipeline.sweep import without_lone_returns
from carctl.sim.track import load_track
from carctl.sim.world import World
from carctl.stack.fast import FastStack

N = 1081
INC = math.radians(270.0) / (N - 1)


def test_a_lone_return_goes_and_a_surface_stays() -> None:
    r = np.full(N, 5.0)
    r[100] = 0.8  # a spurious beam among a wall's returns
    r[300:302] = 1.0  # two agreeing beams: a thin post
    r[500] = np.inf  # no echo stays no echo
    r[700] = 0.01  # below the minimum range: not a return, left as it was
    out = without_lone_returns(Scan(r, -math.radians(135.0), INC, 0.0))
    assert out.ranges[100] == np.inf
    assert np.array_equal(out.ranges[300:302], [1.0, 1.0])
    assert out.ranges[500] == np.inf and out.ranges[700] == 0.01
    keep = np.ones(N, dtype=bool)
    keep[100] = False
    assert np.array_equal(out.ranges[keep], r[keep])


def _laps(drop: bool) -> tuple[str, int, int]:
    config = Config()
    config = config.model_copy(
        update={"sim": config.sim.model_copy(update={"lidar_spurious": 0.02})}
    )
    store = ParamStore()
    store.update({"wall_following.drop_lone_returns": drop})
    track = load_track("seed")
    world = World(track, config, seed=0)
    res = FastStack(world, config, store).run(1, track_name=track.name)
    trips = res.safety_trips["count"]
    return res.ended, res.completed, trips


def test_wf5_laps_through_spurious_beams_only_when_it_drops_them() -> None:
    assert _laps(True) == ("laps", 1, 0)
    ended, completed, trips = _laps(False)
    assert ended != "laps" and completed == 0 and trips > 0  # stood before the e-stop
