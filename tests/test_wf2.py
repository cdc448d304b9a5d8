"""WF2, the reference driver, on constructed scans."""

from __future__ import annotations

import math

import numpy as np

from carctl.config import CarConfig
from carctl.messages import Scan
from carctl.params import LiveParams
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.points import scan_to_points
from carctl.pipeline.registry import make_driver
from carctl.pipeline.wf2 import Wf2Driver, map_clamped, wf2_split
from tests import scangen as g


def _run(scan: Scan, n: int = 1, driver: Wf2Driver | None = None):  # type: ignore[no-untyped-def]
    d = driver or Wf2Driver(CarConfig())
    req = None
    for k in range(n):
        s = Scan(scan.ranges, scan.angle_min, scan.angle_increment, 0.025 * k)
        req = d.step(s, LiveParams(), VehicleEstimate(speed=2.0))
    assert req is not None
    return req


def test_map_clamped() -> None:
    assert map_clamped(2.0, 2.0, 30.0) == 0.0
    assert map_clamped(16.0, 2.0, 30.0) == 0.5
    assert map_clamped(99.0, 2.0, 30.0) == 1.0


def test_split_separates_corridor_walls() -> None:
    pts = scan_to_points(g.cast(g.corridor(), noise=0.01), 220.0, 30.0)
    k = wf2_split(pts)
    # The plain largest gap may fall between grazing far returns of one wall (WF2's known
    # weakness on long straights, which WF5's split fixes); the near walls are split right.
    near = pts.ranges < 10.0
    assert np.all(pts.y[k:][near[k:]] > 0.6) and np.all(pts.y[:k][near[:k]] < -0.6)


def test_corridor_straight_and_speed_ramps_up() -> None:
    scan = g.cast(g.corridor(), noise=0.01)
    first = _run(scan)
    later = _run(scan, n=40)
    assert abs(later.steering) < 0.05
    assert later.speed > first.speed  # the relative speed ramps at 0.4 / s
    assert later.limited_by in ("ramp", "radius", "free_distance", "error")


def test_offset_steers_back() -> None:
    assert _run(g.cast(g.corridor(offset=0.3))).steering < 0
    assert _run(g.cast(g.corridor(offset=-0.3))).steering > 0


def test_curves_steer_into_them() -> None:
    assert _run(g.cast(g.curve(4.0))).steering > 0
    assert _run(g.cast(g.curve(4.0, left=False))).steering < 0


def test_steering_within_hardware_limit_and_no_walls_stop() -> None:
    req = _run(g.cast(g.corner90(1.5)), n=5)
    assert abs(req.steering) <= CarConfig().max_steering_angle + 1e-12
    stop = _run(Scan(np.full(1081, np.inf), -2.35, 0.00436, 0.0))
    assert stop.speed == 0.0 and math.isfinite(stop.steering)


def test_registered() -> None:
    assert make_driver("wf2", CarConfig()).name == "wf2"
