"""The emergency stop brakes for surfaces, not for single stray returns: a LiDAR with a few
per cent of spurious beams (dust, cables, reflections) would otherwise stop the car in most
scans, while anything the car can hit spans several adjacent beams."""

from __future__ import annotations

import math

import numpy as np

from carctl.config import Config, SafetyConfig
from carctl.messages import Scan
from carctl.pipeline.sweep import stopping_distance, supported_returns
from carctl.safety.estop import EmergencyStop

CFG = Config()
N = 1081
INC = math.radians(270.0) / (N - 1)
AMIN = -math.radians(135.0)


def _clear_scan() -> Scan:
    return Scan(np.full(N, np.inf), AMIN, INC, 0.0)


def _beam(angle: float) -> int:
    return round((angle - AMIN) / INC)


def _stop(min_beams: int) -> EmergencyStop:
    safety = SafetyConfig(estop_min_beams=min_beams, estop_hold=0.5)
    return EmergencyStop(safety, CFG.car, CFG.lidar.mount_x)


def test_runs_of_agreeing_beams_are_kept_and_lone_returns_dropped() -> None:
    r = np.array([5.0, 1.0, 5.0, 5.05, 5.1, np.inf, 2.0, 2.02, np.nan, 3.0, 3.01, 3.02])
    valid = np.isfinite(r)
    got = supported_returns(r, valid, 3)
    # 1.0 is alone between two 5 m beams; 2.0/2.02 is a run of two; 5.0 at index 0 is
    # alone (its neighbour 1.0 disagrees); 5.0-5.1 and 3.0-3.02 are runs of three.
    want = [False, False, True, True, True, False, False, False, False, True, True, True]
    assert got.tolist() == want
    assert supported_returns(r, valid, 2)[6:8].tolist() == [True, True]
    assert supported_returns(r, valid, 1).tolist() == valid.tolist()


def test_a_single_stray_return_ahead_does_not_stop_the_car() -> None:
    ranges = np.full(N, np.inf)
    ranges[_beam(0.0)] = 0.8  # one spurious return straight ahead, well inside the reach
    scan = Scan(ranges, AMIN, INC, 0.0)
    stop = _stop(3)
    assert not stop.update(scan, 5.0, 0.9, 0.0)
    assert stop.nearest == math.inf
    # The same return with every return counting trips it: the filter is what holds it.
    assert _stop(1).update(scan, 5.0, 0.9, 0.0)


def test_a_thin_pole_ahead_still_stops_the_car() -> None:
    ranges = np.full(N, np.inf)
    distance, width = 2.0, 0.03  # a 3 cm pole 2 m ahead spans about 3 beams
    for i in range(N):
        a = AMIN + i * INC
        if abs(distance * math.tan(a)) <= width / 2.0:
            ranges[i] = distance / math.cos(a)
    assert int(np.isfinite(ranges).sum()) >= 3
    scan = Scan(ranges, AMIN, INC, 0.0)
    stop = _stop(3)
    assert stop.update(scan, 6.0, 0.9, 0.0)  # reach at 6 m/s: 2.0 m + 0.3 m margin
    assert stop.nearest < distance
    # Cleared, it holds for estop_hold, then lets the car go.
    assert stop.update(_clear_scan(), 6.0, 0.9, 0.3)
    assert not stop.update(_clear_scan(), 6.0, 0.9, 0.6)


def test_spurious_beams_at_two_per_cent_never_stop_a_car_on_an_empty_straight() -> None:
    rng = np.random.default_rng(7)
    stop = _stop(CFG.safety.estop_min_beams)
    reach = stopping_distance(6.0, 0.9, stop.config.estop_margin)
    hits = 0
    for k in range(2000):
        ranges = np.full(N, np.inf)
        stray = rng.random(N) < 0.02
        ranges[stray] = rng.uniform(0.1, 3.0, int(stray.sum()))
        stop.update(Scan(ranges, AMIN, INC, float(k) / 40.0), 6.0, 0.9, float(k) / 40.0)
        hits += stop.nearest < reach  # each scan on its own, whatever the hold does
    assert hits == 0 and not stop.active
