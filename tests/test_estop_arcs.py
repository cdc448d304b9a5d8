"""The emergency stop's corridor test over several arcs at once (carctl/pipeline/sweep.py)
gives, to the bit, what the corridor test of one arc at a time gave (its reference is kept
here)."""

from __future__ import annotations

import math

import numpy as np

from carctl.config import Config
from carctl.messages import Scan
from carctl.pipeline.sweep import TIGHTER_ARCS, spaced_from_zero
from carctl.safety.estop import EmergencyStop
from carctl.sim.obstacles import auto_obstacles
from carctl.sim.track import load_track
from carctl.sim.world import World

CFG = Config()


def _one_arc(stop: EmergencyStop, scan: Scan, steering: float) -> float:
    """The corridor test as it was: every return, one arc."""
    valid = np.isfinite(scan.ranges) & (scan.ranges >= scan.range_min)
    r = np.where(valid, scan.ranges, 0.0)
    x = r * np.cos(scan.angles) + stop.mount_x
    y = r * np.sin(scan.angles)
    half = stop.car.width / 2.0 + stop.config.estop_side_margin
    curvature = math.tan(steering) / stop.car.wheelbase
    if abs(curvature) < 1e-3:
        along, lateral = x, np.abs(y)
    else:
        radius = 1.0 / abs(curvature)
        side = y if curvature > 0 else -y
        along = np.arctan2(x, radius - side) * radius
        lateral = np.abs(np.hypot(x, side - radius) - radius)
    along = along - stop.car.length / 2.0
    inside = valid & (lateral <= half) & (along > 0.0)
    return float(np.min(along[inside])) if np.any(inside) else math.inf


def test_arcs_at_once_equal_one_arc_at_a_time() -> None:
    track = load_track("seed")
    world = World(track, CFG, auto_obstacles(track, 8, 1), seed=3)
    stop = EmergencyStop(CFG.safety, CFG.car, CFG.lidar.mount_x)
    rng = np.random.default_rng(0)
    checked = 0
    for k in range(0, len(track.centerline), 40):
        p, t = track.point_at(float(k) * track.length / len(track.centerline))
        yaw = math.atan2(float(t[1]), float(t[0])) + rng.normal(0.0, 0.3)
        world.vehicle.reset(float(p[0]) + rng.normal(0, 0.3), float(p[1]), yaw)
        scan = world.scan()
        one_way = [float(a) for a in np.linspace(0.0, rng.uniform(-0.4, 0.4), 6)]
        for arcs in (one_way, [0.3, -0.2, 0.0, 0.001], [rng.uniform(-0.4, 0.4)]):
            got = stop.sweep.nearest_on_arcs(*stop.sweep.returns(scan), arcs)
            want = [_one_arc(stop, scan, a) for a in arcs]
            assert got == want
            checked += sum(math.isfinite(v) for v in want)
    assert checked > 100  # most corridors had a return in them


def test_tighter_arcs_are_linspace_to_the_bit() -> None:
    """The arcs the stop tries are np.linspace's angles, without its per-call cost."""
    rng = np.random.default_rng(1)
    limits = [0.02, -0.02, 0.35, -0.35, 1.0 / 3.0, *rng.uniform(-0.6, 0.6, 2000)]
    for stop in limits:
        want = np.linspace(0.0, float(stop), TIGHTER_ARCS)
        got = np.asarray(spaced_from_zero(float(stop), TIGHTER_ARCS))
        assert got.tobytes() == want.tobytes()
