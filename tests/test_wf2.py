"""WF2, the reference driver, on constructed scans."""

from __future__ import annotations

import math

import numpy as np
import pytest

from carctl.config import CarConfig
from carctl.messages import Scan
from carctl.params import LiveParams
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.points import scan_to_points
from carctl.pipeline.registry import make_driver
from carctl.pipeline.wf2 import Wf2Driver, barrier_distance, map_clamped, wf2_split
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


def test_registered_under_its_name_drives_as_wf2() -> None:
    driver = make_driver("wf2", CarConfig())
    assert driver.name == "wf2"
    scan = g.cast(g.curve(4.0))
    got, want = _run(scan, n=3, driver=driver), _run(scan, n=3)  # type: ignore[arg-type]
    assert (got.speed, got.steering, got.limited_by) == (want.speed, want.steering, want.limited_by)


def test_barrier_is_the_farthest_return_ahead_not_the_nearest() -> None:
    # A 90° corner 3 m ahead: the straight ahead ends at the outer wall (x = 3 + width),
    # but the central beams also reach down the corridor; the barrier is the farthest one.
    scan = g.cast(g.corner90(3.0))
    pts = scan_to_points(scan, 220.0, 30.0)
    barrier = barrier_distance(scan, pts)
    assert 3.0 < barrier < 30.0
    assert barrier >= float(pts.x[np.abs(pts.angles) < 0.01].max()) - 1e-9


def test_error_is_normalised_by_the_look_ahead() -> None:
    req = _run(g.cast(g.corridor(offset=0.3)))
    debug = req.debug
    assert debug["error"] == pytest.approx(debug["target"][1] / debug["predicted"][0])


def test_speed_maps_relative_speed_onto_min_max() -> None:
    params = LiveParams()
    low, high = params.wf2.wf2_min_speed, params.wf2.wf2_max_speed
    req = _run(g.cast(g.corridor(), noise=0.01), n=80)
    rel = req.debug["relative_speed"]
    assert req.speed == pytest.approx(low + (high - low) * rel)
    assert _run(g.cast(g.corridor())).speed >= low  # standing start: the throttle floor


def test_steering_shrinks_at_high_relative_speed() -> None:
    scan = g.cast(g.corridor(offset=0.3))
    slow = Wf2Driver(CarConfig())
    fast = Wf2Driver(CarConfig())
    fast._relative = 1.0  # as if at full relative speed
    s = slow.step(scan, LiveParams(), VehicleEstimate(speed=2.0))
    f = fast.step(scan, LiveParams(), VehicleEstimate(speed=2.0))
    assert f.debug["relative_speed"] > s.debug["relative_speed"]
    # Same error at a longer look-ahead is smaller; the steering shrinks on top of that.
    assert abs(f.steering) < abs(s.steering) * 0.75
