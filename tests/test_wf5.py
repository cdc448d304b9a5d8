"""WF5 stage by stage on constructed scans with known geometry, and the whole driver."""

from __future__ import annotations

import math

import numpy as np
import pytest

from carctl.config import CarConfig
from carctl.messages import Scan, SpeedAdjust
from carctl.params import LiveParams, WallFollowingParams
from carctl.pipeline import physics, wf5
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.circle import Circle, fit_circle
from carctl.pipeline.curve import CurveDirection, analyse_curve, detect_curve, trace_centre
from carctl.pipeline.points import scan_to_points
from carctl.pipeline.recognition import recognise
from carctl.pipeline.registry import make_driver
from carctl.pipeline.target import centre_target, farthest_target, tangent_target
from carctl.pipeline.walls import Walls, split_walls
from carctl.pipeline.wf5 import (
    ARC_CHOICES,
    FREE_DISTANCE_MARGIN,
    Wf5Driver,
    checked_target,
    clear_steering,
    free_distance,
    free_distances,
    predicted_distance,
    speed_floor,
    steering_bound,
)
from tests import scangen as g
from tests.recognition_scenes import points, segment

P = WallFollowingParams()


def _analyse(scan: Scan, params: WallFollowingParams = P):  # type: ignore[no-untyped-def]
    pts = scan_to_points(scan, params.usable_laser_range, params.max_laser_range)
    walls = split_walls(pts, params.usable_laser_range_wall_detection)
    left = fit_circle(walls.left_x, walls.left_y)
    right = fit_circle(walls.right_x, walls.right_y)
    return pts, walls, analyse_curve(walls, left, right, params.radius_curve_entry_proportion)


def _step(scan: Scan, speed: float = 3.0, params: LiveParams | None = None):  # type: ignore[no-untyped-def]
    driver = Wf5Driver(CarConfig())
    return driver.step(scan, params or LiveParams(), VehicleEstimate(speed=speed))


# --- points -------------------------------------------------------------------------


def test_points_keep_usable_field_of_view_and_range() -> None:
    scan = g.cast(g.corridor())
    pts = scan_to_points(scan, 240.0, 30.0)
    assert pts.size > 0
    assert np.all(np.abs(pts.angles) <= math.radians(120.0) + 1e-12)
    assert np.all(np.isfinite(pts.x)) and np.all(pts.ranges <= 30.0)
    near = scan_to_points(scan, 240.0, 5.0)
    assert near.size < pts.size and np.all(near.ranges <= 5.0)


def test_points_of_all_invalid_and_empty_scans_are_empty() -> None:
    bad = Scan(np.full(1081, np.inf), -2.35, 0.00436, 0.0)
    nan = Scan(np.full(1081, np.nan), -2.35, 0.00436, 0.0)
    empty = Scan(np.empty(0), -2.35, 0.00436, 0.0)
    for scan in (bad, nan, empty):
        assert scan_to_points(scan, 240.0, 30.0).size == 0


# --- walls and circles ----------------------------------------------------------------


@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_straight_corridor_splits_into_two_straight_walls(noise: float) -> None:
    _, walls, curve = _analyse(g.cast(g.corridor(), noise=noise))
    assert np.all(walls.left_y > 0.6) and np.all(walls.right_y < -0.6)
    assert curve.left.r > 1000 and curve.right.r > 1000
    assert math.isclose(curve.left.distance(0, 0), 0.7, abs_tol=0.02)
    assert math.isclose(curve.right.distance(0, 0), 0.7, abs_tol=0.02)
    assert curve.direction is CurveDirection.NONE


@pytest.mark.parametrize("left", [True, False])
@pytest.mark.parametrize("radius", [3.0, 8.0])
def test_curve_of_known_radius_fits_both_walls(left: bool, radius: float) -> None:
    _, _walls, curve = _analyse(g.cast(g.curve(radius, left=left), noise=0.01))
    sign = 1.0 if left else -1.0
    inner, outer = (curve.left, curve.right) if left else (curve.right, curve.left)
    assert math.isclose(inner.r, radius - 0.7, rel_tol=0.03)
    assert math.isclose(outer.r, radius + 0.7, rel_tol=0.03)
    for c in (inner, outer):
        assert math.isclose(c.cy, sign * radius, rel_tol=0.03)
        assert abs(c.cx) < 0.1
    # Inside a curve no curve lies ahead.
    assert curve.direction is CurveDirection.NONE


@pytest.mark.parametrize("left", [True, False])
def test_90_degree_corner_gives_curve_entry_and_upper_wall(left: bool) -> None:
    _, _walls, curve = _analyse(g.cast(g.corner90(6.0, left=left), noise=0.01))
    assert curve.direction is (CurveDirection.LEFT if left else CurveDirection.RIGHT)
    assert curve.entry is not None
    sign = 1.0 if left else -1.0
    assert math.isclose(curve.entry[0], 6.0, abs_tol=0.15)
    assert math.isclose(curve.entry[1], sign * 0.7, abs_tol=0.05)
    assert curve.upper.valid and curve.upper.r < 3.0
    assert np.all(curve.upper_x > curve.entry[0] - 1.5)
    # The walls before the entry were refitted: the outer one is straight again.
    outer = curve.right if left else curve.left
    assert outer.r > 100 and math.isclose(outer.distance(0, 0), 0.7, abs_tol=0.03)


def test_single_wall_leaves_the_other_side_empty() -> None:
    for y in (0.8, -0.8):
        _, walls, curve = _analyse(g.cast(g.single_wall(y)))
        present, absent = (walls.left_y, walls.right_y) if y > 0 else (walls.right_y, walls.left_y)
        assert present.shape[0] > 100 and absent.shape[0] == 0
        assert (curve.left.valid, curve.right.valid) == (y > 0, y < 0)


def test_curve_detection_rules() -> None:
    straight_left = Circle(0.0, 1e4, 1e4)
    bending_right_wall = Circle(2.0, 3.0, 4.0)  # right wall's centre on the left
    assert detect_curve(straight_left, bending_right_wall, 1.1) is CurveDirection.LEFT
    mirrored = detect_curve(Circle(2.0, -3.0, 4.0), Circle(0.0, -1e4, 1e4), 1.1)
    assert mirrored is CurveDirection.RIGHT
    # Concentric walls of a curve the car is in: no curve ahead.
    assert detect_curve(Circle(0, 5, 4.3), Circle(0, 5, 5.7), 1.1) is CurveDirection.NONE


# --- predicted point and targets --------------------------------------------------------


def test_predicted_distance_grows_with_speed_up_to_the_cap() -> None:
    assert math.isclose(predicted_distance(0.0, 1.0), 0.1)
    assert math.isclose(predicted_distance(2.0, 1.0), 0.8)
    assert math.isclose(predicted_distance(10.0, 1.0), 1.0)


@pytest.mark.parametrize("offset", [0.0, 0.3, -0.3])
def test_all_target_methods_aim_back_to_the_centre_of_a_corridor(offset: float) -> None:
    pts, _, curve = _analyse(g.cast(g.corridor(offset=offset)))
    for tx, ty in (
        centre_target(curve, 1.0),
        tangent_target(curve, 1.0, 0.3),
        farthest_target(curve, pts, 1.0, 0.3, 30.0),
    ):
        assert tx > 0.5
        if offset == 0.0:
            assert abs(ty) < 0.02
        else:
            assert ty * offset < 0  # toward the centre, away from the near wall
    tx, ty = centre_target(curve, 1.0)
    assert math.isclose(ty, -offset, abs_tol=0.02)


def test_farthest_target_reaches_far_in_a_straight_and_short_before_a_corner() -> None:
    pts, _, curve = _analyse(g.cast(g.corridor()))
    far_x, _ = farthest_target(curve, pts, 1.0, 0.3, 30.0)
    pts_c, _, curve_c = _analyse(g.cast(g.corner90(6.0)))
    corner_x, _ = farthest_target(curve_c, pts_c, 1.0, 0.3, 30.0)
    assert far_x > 15.0
    assert corner_x < 8.0


def test_targets_turn_into_a_curve() -> None:
    for left in (True, False):
        _pts, _, curve = _analyse(g.cast(g.curve(4.0, left=left)))
        sign = 1.0 if left else -1.0
        for _, ty in (centre_target(curve, 1.5), tangent_target(curve, 1.5, 0.3)):
            assert ty * sign > 0.05


# --- physics ------------------------------------------------------------------------


def test_braking_point_matches_hand_computation() -> None:
    # s = 10 m, v0 = 6, vt = 3, a = 0.9 * 9.81 = 8.829, c = 0.45:
    # s_b = 5 + (36 - 9) / 35.316 + 0.45 = 5 + 0.76453 + 0.45 = 6.21453
    a = 0.9 * 9.81
    assert math.isclose(physics.braking_point(10.0, 6.0, 3.0, a, 0.45), 6.21453, abs_tol=1e-4)
    # Peak speed: sqrt(8.829 * 10 + (36 + 9) / 2) = sqrt(110.79) = 10.5257
    assert math.isclose(physics.peak_speed(10.0, 6.0, 3.0, a), 10.5257, abs_tol=1e-3)
    # Far away: accelerate toward the peak; close: brake toward vt.
    assert physics.braking_speed(10.0, 6.0, 3.0, a, 0.45) > 6.0
    assert physics.braking_speed(2.0, 6.0, 3.0, a, 0.45) == 3.0


def test_corner_speed_is_sqrt_mu_g_r() -> None:
    assert math.isclose(physics.corner_speed(0.5, 2.0), math.sqrt(9.81))


def test_steering_limit_matches_hand_computation() -> None:
    # v = 4, μ = 0.5: r_min = 16 / 4.905 = 3.26198; psi = atan(0.325 / sqrt(3.26198² - 0.1625²))
    # = atan(0.325 / 3.25793) = 0.099425 rad
    assert math.isclose(physics.steering_limit(4.0, 0.5, 0.325), 0.099425, abs_tol=1e-5)
    assert physics.steering_limit(0.0, 0.5, 0.325) == math.pi / 2
    r = physics.radius_for_steering(0.099425, 0.325)
    assert math.isclose(r, 3.26198, rel_tol=1e-4)


def test_steering_limit_binds_above_the_floor() -> None:
    car = CarConfig()
    p = WallFollowingParams(min_possible_steering_angle=0.05)
    slow = steering_bound(p, car, 0.5, 0.5)
    fast = steering_bound(p, car, 6.0, 0.5)
    assert slow == car.max_steering_angle  # slow: the hardware limit
    assert fast < 0.1 < slow  # fast: the friction limit binds
    floor = steering_bound(p, car, 50.0, 0.5)
    assert math.isclose(floor, 0.05 * car.max_steering_angle)


# --- the whole driver -------------------------------------------------------------------


def test_driver_is_registered_and_default() -> None:
    assert LiveParams().general.driver == "wf5"
    assert make_driver("wf5", CarConfig()).name == "wf5"


def test_corridor_drives_straight_at_max_speed() -> None:
    params = LiveParams(wall_following=WallFollowingParams(max_speed=8.0))
    req = _step(g.cast(g.corridor(), noise=0.01), speed=5.0, params=params)
    assert abs(req.steering) < 0.02
    assert req.speed == 8.0 and req.limited_by == "max_speed"
    assert req.debug["curve"] == "none"


def test_offset_car_steers_back_within_the_speed_limit() -> None:
    req = _step(g.cast(g.corridor(offset=0.3)), speed=4.0)
    mu = LiveParams().general.dynamic_friction
    assert req.steering < 0
    assert abs(req.steering) <= physics.steering_limit(4.0, mu, 0.325) + 1e-12


def test_curve_speed_is_the_corner_speed_of_its_radius() -> None:
    params = LiveParams(wall_following=WallFollowingParams(max_speed=20.0))
    req = _step(g.cast(g.curve(5.0)), speed=2.0, params=params)
    mu = params.general.dynamic_friction
    # The wall circles give the radius; the traced centre line gives the same bend, taken
    # with the steering's share of the friction.
    assert req.limited_by in ("corner", "preview")
    low = physics.corner_speed(wf5.TURN_GRIP * mu, 5.0)
    assert low * 0.97 <= req.speed <= physics.corner_speed(mu, 5.0) * 1.03
    assert req.steering > 0


def test_corner_ahead_brakes_when_too_fast() -> None:
    params = LiveParams(wall_following=WallFollowingParams(max_speed=20.0))
    far = _step(g.cast(g.corner90(12.0)), speed=3.0, params=params)
    near = _step(g.cast(g.corner90(2.0)), speed=6.0, params=params)
    assert far.debug["curve"] == "left" and near.debug["curve"] == "left"
    assert far.speed > 3.0  # still room to accelerate
    assert near.speed < 6.0 and near.debug["speed_terms"]["braking"] < 6.0
    assert near.limited_by.removesuffix("+grip") in ("braking", "free_distance", "min_speed")


def test_debug_carries_what_the_hud_draws() -> None:
    req = _step(g.cast(g.corner90(5.0), noise=0.01))
    d = req.debug
    for key in (
        "left_points",
        "right_points",
        "upper_points",
        "left_circle",
        "right_circle",
        "upper_circle",
        "curve_entry",
        "predicted",
        "target",
        "speed_limit",
        "limited_by",
    ):
        assert key in d
    assert d["upper_circle"] is not None and d["curve_entry"] is not None
    assert 0 < len(d["left_points"]) <= 2 * 60 and len(d["left_points"][0]) == 2
    assert d["limited_by"] == req.limited_by and d["speed_limit"] == req.speed_limit


@pytest.mark.parametrize(
    "scan",
    [
        Scan(np.full(1081, np.inf), -2.35, 0.00436, 0.0),
        Scan(np.empty(0), -2.35, 0.00436, 0.0),
    ],
)
def test_no_walls_stops(scan: Scan) -> None:
    req = _step(scan)
    assert req.speed == 0.0 and req.steering == 0.0 and req.limited_by == "no walls"


def test_free_distance_follows_the_steered_arc() -> None:
    pts = scan_to_points(g.cast(g.curve(5.0)), 240.0, 30.0)
    straight = free_distance(pts, 0.0, 0.15)
    along = free_distance(pts, 1.0 / 5.0, 0.15)
    assert 2.0 < straight < 3.5  # the outer wall of the curve straight ahead
    assert along > 2.0 * straight  # the arc of the curve itself stays clear


def test_free_distances_of_many_arcs_equal_each_arcs_own_to_the_bit() -> None:
    # A curve's walls with a box in it and scattered returns, every arc from full lock
    # left to right (straight among them) and two nearly straight ones.
    rng = np.random.default_rng(3)
    scatter = rng.uniform((-2.0, -3.0), (6.0, 3.0), (300, 2))
    box = np.vstack((segment(2.0, 0.1, 2.0, 0.4), segment(2.0, 0.4, 2.5, 0.4)))
    pts = scan_to_points(g.cast(g.curve(5.0)), 240.0, 30.0)
    scene = points(np.column_stack((pts.x, pts.y)), scatter, box)
    wheelbase = 0.325
    curvatures = [math.tan(a) / wheelbase for a in np.linspace(-0.5, 0.5, ARC_CHOICES)]
    curvatures += [5e-4, -2e-3]
    many = free_distances(scene, curvatures, 0.18)
    each = [free_distance(scene, k, 0.18) for k in curvatures]
    assert many.tolist() == each
    assert math.isfinite(min(each)) and max(each) > min(each)
    assert free_distances(points(np.zeros((0, 2))), curvatures, 0.18).tolist() == [math.inf] * 27


def test_a_blocked_steered_arc_gives_way_to_the_nearest_clear_one() -> None:
    # A post 1 m ahead, 5 cm left: the straight arc meets it. Of the arcs clear of it for
    # 1.5 m, the one nearest straight on is taken: to the right, its next step toward
    # straight blocked.
    wheelbase, half, bound, need = 0.325, 0.18, 0.5, 1.5
    post = points(np.array([[1.0, 0.05]]))
    assert clear_steering(points(np.array([[3.0, 0.0]])), 0.0, bound, wheelbase, half, need) == 0.0
    chosen = clear_steering(post, 0.0, bound, wheelbase, half, need)
    assert chosen < 0.0
    assert free_distance(post, math.tan(chosen) / wheelbase, half) >= need
    nearer = chosen + 2.0 * bound / (ARC_CHOICES - 1)
    assert free_distance(post, math.tan(nearer) / wheelbase, half) < need
    # Returns beyond the need along every arc change nothing (the steering skips them).
    far = np.column_stack((np.full(50, need + half + 0.1), np.linspace(-2.0, 2.0, 50)))
    assert (
        clear_steering(points(np.array([[1.0, 0.05]]), far), 0.0, bound, wheelbase, half, need)
        == chosen
    )
    # A wall across the way: no arc is clear, the one running clear the farthest is taken.
    wall = points(segment(0.8, -3.0, 0.8, 3.0))
    blocked = clear_steering(wall, 0.0, bound, wheelbase, half, need)
    straight = free_distance(wall, 0.0, half)
    assert free_distance(wall, math.tan(blocked) / wheelbase, half) > straight
    assert abs(blocked) == pytest.approx(bound)


def test_the_speed_floor_yields_to_a_return_close_ahead_only_with_avoidance() -> None:
    a = 0.9 * 9.81
    plain, avoiding = WallFollowingParams(), WallFollowingParams(use_obstacle_avoidance=True)
    assert speed_floor(plain, 0.25, a) == (plain.min_speed, "min_speed")
    assert speed_floor(avoiding, math.inf, a) == (avoiding.min_speed, "min_speed")
    assert speed_floor(avoiding, 1.0, a) == (avoiding.min_speed, "min_speed")
    floor, why = speed_floor(avoiding, 0.25, a)
    assert why == "free_distance"
    assert floor == pytest.approx(math.sqrt(2 * a * (0.25 - FREE_DISTANCE_MARGIN)))
    assert speed_floor(avoiding, 0.1, a) == (0.0, "free_distance")


def test_single_wall_keeps_its_distance() -> None:
    req = _step(g.cast(g.single_wall(0.8)), speed=2.0)
    assert math.isfinite(req.steering) and abs(req.steering) < 0.05
    assert req.speed > 0


@pytest.mark.parametrize("method", [0, 1, 2])
def test_every_target_method_drives_a_curve(method: int) -> None:
    params = LiveParams(wall_following=WallFollowingParams(target_method=method))
    req = _step(g.cast(g.curve(4.0), noise=0.01), speed=2.0, params=params)
    assert req.steering > 0 and req.speed > 0


def test_advanced_trajectory_moves_the_target_outside_before_a_curve() -> None:
    base = LiveParams()
    adv = LiveParams(
        wall_following=WallFollowingParams(
            advanced_trajectory=1.0, advanced_trajectory_distance=10.0
        )
    )
    scan = g.cast(g.corner90(6.0))
    plain = _step(scan, params=base).debug["target"]
    outside = _step(scan, params=adv).debug["target"]
    assert outside[1] < plain[1] - 0.2  # left curve: the outside is to the right


# --- centre-line preview and the checks added for real tracks ------------------------


def _walls(scan: Scan) -> Walls:
    return split_walls(scan_to_points(scan, 240.0, 30.0), 200.0)


def test_trace_follows_a_straight_corridor() -> None:
    pr = trace_centre(_walls(g.cast(g.corridor(), noise=0.01)))
    assert pr.s[-1] > 8.0
    near = pr.x < 8.0
    assert np.all(np.abs(pr.y[near]) < 0.1)
    assert float(pr.curvature[near].max()) < 0.1


def test_trace_measures_the_curvature_of_a_curve() -> None:
    pr = trace_centre(_walls(g.cast(g.curve(5.0))))
    inner = pr.curvature[2:-2]
    assert inner.shape[0] >= 5
    assert np.allclose(inner, 0.2, atol=0.03)


def test_trace_continues_past_a_hidden_inner_wall() -> None:
    # In a 3 m curve the inner wall hides behind its tangent point 2.1 m along the arc;
    # past it the trace keeps half a track width off the outer wall and turns with it.
    pr = trace_centre(_walls(g.cast(g.curve(3.0))))
    assert pr.s[-1] > 3.5
    assert np.allclose(pr.curvature[2:-2], 1.0 / 3.0, atol=0.05)


def test_trace_and_speed_follow_a_chicane() -> None:
    scan = g.cast(g.chicane())
    pr = trace_centre(_walls(scan))
    after = pr.x > 6.5
    assert after.any() and np.all(np.abs(pr.y[after] + 0.6) < 0.1)
    bends = pr.curvature[(pr.x > 2.5) & (pr.x < 7.0)]
    assert float(bends.max()) > 0.15  # both kinks show, though the circles span them
    params = LiveParams(wall_following=WallFollowingParams(max_speed=20.0))
    req = _step(scan, speed=6.0, params=params)
    straight = _step(g.cast(g.corridor()), speed=6.0, params=params)
    assert req.debug["speed_terms"]["preview"] < straight.debug["speed_terms"]["preview"]


def test_checked_target_replaces_a_stray_circle_target() -> None:
    walls = _walls(g.cast(g.corridor()))
    tx, ty = checked_target(walls, (1.0, 0.6), 1.0)  # circles that no longer fit the walls
    assert abs(ty) < 0.05 and abs(tx - 1.0) < 0.1
    assert checked_target(walls, (1.0, 0.05), 1.0) == (1.0, 0.05)


def test_loaded_turn_limits_the_speed_change_to_the_friction_circle() -> None:
    params = LiveParams(wall_following=WallFollowingParams(max_speed=20.0))
    mu = params.general.dynamic_friction
    req = _step(g.cast(g.curve(2.0)), speed=6.0, params=params)
    lateral = physics.lateral_acceleration(6.0, req.steering, 0.325)
    assert lateral > wf5.LOADED_SHARE * mu * physics.G
    loss = physics.longitudinal_room(6.0, req.steering, wf5.BRAKE_GRIP * mu, 0.325, wf5.BRAKE_FLOOR)
    assert req.limit_label.endswith("+grip") and SpeedAdjust.GRIP in req.adjusted
    assert req.speed == pytest.approx(6.0 - loss * wf5.SCAN_PERIOD)


def test_a_loaded_turn_plans_its_braking_with_what_the_turn_leaves(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A bend tightening ahead of a car already loaded sideways: braking for it must be
    # planned with the friction circle's remainder, not with straight-line braking.
    params = LiveParams(wall_following=WallFollowingParams(max_speed=20.0))
    loaded = {}
    for name, scan in [("curve", g.cast(g.curve(2.0))), ("chicane", g.cast(g.chicane()))]:
        loaded[name] = _step(scan, speed=8.0, params=params)
    straight = _step(g.cast(g.corridor()), speed=8.0, params=params)
    monkeypatch.setattr(wf5, "LOADED_SHARE", math.inf)  # as if no turn ever loaded the car
    for name, scan in [("curve", g.cast(g.curve(2.0))), ("chicane", g.cast(g.chicane()))]:
        req = loaded[name]
        assert req.limit_label.endswith("+grip")
        unloaded = _step(scan, speed=8.0, params=params)
        assert req.debug["speed_terms"]["preview"] < unloaded.debug["speed_terms"]["preview"] - 0.1
    same = _step(g.cast(g.corridor()), speed=8.0, params=params)
    assert same.debug["speed_terms"] == straight.debug["speed_terms"]


def test_braking_envelope_is_the_braking_point_law() -> None:
    s, vt, a, c = 6.0, 3.0, 5.0, 0.45
    v = physics.braking_envelope(s, vt, a, c)
    assert v == pytest.approx(math.sqrt(vt * vt + 2.0 * a * (s - 2.0 * c)))
    assert s > physics.braking_point(s, v - 0.01, vt, a, c)  # below it: may still speed up
    assert s < physics.braking_point(s, v + 0.01, vt, a, c)  # above it: past the point


def test_longitudinal_room_against_hand_values() -> None:
    grip = 0.9 * physics.G
    assert physics.longitudinal_room(5.0, 0.0, 0.9, 0.325) == pytest.approx(grip)
    lateral = 25.0 * math.tan(0.05) / 0.325
    assert physics.lateral_acceleration(5.0, 0.05, 0.325) == pytest.approx(lateral)
    room = physics.longitudinal_room(5.0, 0.05, 0.9, 0.325)
    assert room == pytest.approx(math.sqrt(grip * grip - lateral * lateral))
    assert physics.longitudinal_room(9.0, 0.3, 0.9, 0.325, 0.3) == pytest.approx(0.3 * grip)


# --- use_voxel: walls from the recognition chain -----------------------------------


def _voxel_params(use_voxel: bool = True) -> LiveParams:
    base = LiveParams()
    wf = base.wall_following.model_copy(update={"use_voxel": use_voxel})
    return base.model_copy(update={"wall_following": wf})


@pytest.mark.parametrize(
    "segments",
    [
        g.corridor(),
        g.corridor(offset=0.3),
        g.corridor(offset=-0.3),
        g.curve(5.0, left=True),
        g.curve(5.0, left=False),
    ],
    ids=["corridor", "offset-left", "offset-right", "curve-left", "curve-right"],
)
def test_use_voxel_steers_like_the_split(segments: np.ndarray) -> None:  # type: ignore[type-arg]
    scan = g.cast(segments, noise=0.01)
    plain = _step(scan, params=_voxel_params(False))
    voxel = _step(scan, params=_voxel_params(True))
    if abs(plain.steering) > 0.02:
        assert np.sign(voxel.steering) == np.sign(plain.steering)
    else:
        assert abs(voxel.steering) < 0.02
    assert voxel.limited_by == plain.limited_by
    assert voxel.speed > 0.0


def test_use_voxel_off_is_the_split() -> None:
    scan = g.cast(g.curve(5.0), noise=0.01)
    a = _step(scan, params=LiveParams())
    b = _step(scan, params=_voxel_params(False))
    assert (a.speed, a.steering, a.limited_by) == (b.speed, b.steering, b.limited_by)
    assert a.debug == b.debug


def _cluttered_corridor(seed: int) -> Scan:
    scan = g.cast(g.corridor(), noise=0.01)
    rng = np.random.default_rng(seed)
    ranges = scan.ranges.copy()
    k = rng.choice(ranges.size, ranges.size // 50, replace=False)
    ranges[k] = rng.uniform(0.3, 3.0, k.size)  # short returns between the walls
    return Scan(ranges, scan.angle_min, scan.angle_increment, scan.stamp)


@pytest.mark.parametrize("seed", range(5))
def test_use_voxel_finds_the_walls_among_spurious_returns(seed: int) -> None:
    scan = _cluttered_corridor(seed)
    params = _voxel_params(True)
    p = params.wall_following
    points = scan_to_points(scan, p.usable_laser_range, p.max_laser_range)
    walls = wf5.walls_of(recognise(points, params))
    size = params.boxing.voxel_size
    assert walls.left_x.size >= wf5.WALL_MIN_POINTS
    assert walls.right_x.size >= wf5.WALL_MIN_POINTS
    on_left = np.abs(walls.left_y - 0.7) <= size
    on_right = np.abs(walls.right_y + 0.7) <= size
    assert on_left.mean() >= 0.8
    assert on_right.mean() >= 0.8
    assert abs(float(np.median(walls.left_y)) - 0.7) <= size / 2.0
    assert abs(float(np.median(walls.right_y)) + 0.7) <= size / 2.0
    request = _step(scan, params=params)
    assert request.speed > 0.0
    assert request.limited_by != "no walls"


def test_use_voxel_marks_the_recognition_stages() -> None:
    from carctl.pipeline.timing import stage_timings

    scan = g.cast(g.corridor(), noise=0.01)
    out = stage_timings(Wf5Driver(CarConfig()), scan, _voxel_params(True), n=5, warmup=1)
    stages = out["stages"]
    assert isinstance(stages, dict)
    assert {"points", "voxels", "clusters", "walls", "circles", "speed"} <= set(stages)


def test_bench_times_the_voxel_chain_per_stage() -> None:
    from carctl.bench import voxel_params
    from carctl.pipeline.timing import stage_timings

    base = LiveParams()
    params = voxel_params(base)
    assert params.wall_following.use_voxel and not base.wall_following.use_voxel
    scan = g.cast(g.curve(5.0), noise=0.01)
    voxel = stage_timings(make_driver("wf5", CarConfig()), scan, params, n=3, warmup=1)
    plain = stage_timings(make_driver("wf5", CarConfig()), scan, base, n=3, warmup=1)
    assert isinstance(voxel["stages"], dict) and isinstance(plain["stages"], dict)
    assert {"voxels", "clusters"} <= set(voxel["stages"])
    assert not {"voxels", "clusters"} & set(plain["stages"])


def test_on_the_recognition_chain_wf5_still_brakes_for_a_corner_and_a_chicane() -> None:
    """``use_voxel`` (walls from voxels and DBSCAN, free distance from solid voxels) keeps
    the plain driver's answers on the scenes that matter for speed."""
    params = LiveParams(wall_following=WallFollowingParams(max_speed=20.0, use_voxel=True))
    near = _step(g.cast(g.corner90(2.0)), speed=6.0, params=params)
    assert near.debug["curve"] == "left" and near.speed < 6.0
    assert near.limited_by.removesuffix("+grip") in ("braking", "free_distance", "corner")
    chicane = _step(g.cast(g.chicane()), speed=6.0, params=params)
    straight = _step(g.cast(g.corridor()), speed=6.0, params=params)
    assert chicane.debug["speed_terms"]["preview"] < 0.7 * straight.debug["speed_terms"]["preview"]
    assert chicane.speed < straight.speed


def test_where_the_chain_sees_one_wall_wf5_takes_the_split_instead() -> None:
    # Past the apex of a right hairpin: the inner wall ended 0.8 m behind the LiDAR and
    # turns away right, out of the chain's reach beside the car; the outer wall wraps round
    # in front. The chain finds no right wall; the raw split still finds both.
    segments = np.vstack(
        (
            g.polyline([(-2.0, 1.1), (2.0, 1.1), (2.0, -8.0)]),
            g.polyline([(-3.0, -1.1), (-0.8, -1.1), (-0.8, -8.0)]),
        )
    )
    scan = g.cast(segments)
    params = _voxel_params(True)
    p = params.wall_following
    rec = recognise(scan_to_points(scan, p.usable_laser_range, p.max_laser_range), params)
    assert rec.left.n >= wf5.WALL_MIN_POINTS and rec.right.n == 0
    voxel = _step(scan, speed=2.5, params=params)
    plain = _step(scan, speed=2.5, params=_voxel_params(False))
    assert voxel.debug is not None and plain.debug is not None
    assert voxel.debug["right_points"] == plain.debug["right_points"] != []
    assert voxel.steering == pytest.approx(plain.steering) and voxel.steering < -0.1
    assert "recognition" in voxel.debug  # obstacles and free distance still from the chain


def test_the_preview_half_width_is_half_the_gap_between_the_nearest_wall_returns() -> None:
    # A corner's inner wall seen only up to its apex, beside the car; the outer wall long.
    xl = np.linspace(-0.5, 0.4, 10)
    xr = np.linspace(-0.5, 4.0, 40)
    walls = Walls(xl, np.full_like(xl, 0.7), xr, np.full_like(xr, -0.7))
    assert trace_centre(walls).half_width == pytest.approx(0.7, abs=0.02)
    none = Walls(np.zeros(0), np.zeros(0), xr, np.full_like(xr, -0.7))
    assert trace_centre(none).half_width == 0.0


# --- what persists between scans ------------------------------------------------------


def _avoidance_drive(n_scans: int) -> tuple[LiveParams, list[tuple[Scan, VehicleEstimate]]]:
    """The scans and estimates of a closed-loop WF5 drive past boxes on the seed track."""
    from carctl.config import Config
    from carctl.params import ParamStore
    from carctl.runtime.core import OnStep
    from carctl.sim.obstacles import parse_obstacles
    from carctl.sim.track import load_track
    from carctl.sim.world import World
    from carctl.stack.fast import FastStack

    config = Config()
    track = load_track("seed")
    world = World(track, config, parse_obstacles("auto:6:2", track), seed=0)
    store = ParamStore(LiveParams().model_copy())
    store.update({"general.driver": "wf5", "wall_following.use_obstacle_avoidance": True})
    stack = FastStack(world, config, store, driver=Wf5Driver(config.car))
    inputs: list[tuple[Scan, VehicleEstimate]] = []
    stack.core.observers.append(OnStep(lambda i, scan, est, _: inputs.append((scan, est))))
    session = stack.session(1, track_name=track.name)
    while not session.done and len(inputs) < n_scans:
        session.step()
    return store.current, inputs


def test_all_that_persists_between_scans_is_the_drivers_state() -> None:
    """A driver given a copy of another's ``state`` mid-drive answers every later scan as
    that one does, and a reset driver as a new one: no state hides elsewhere."""
    import copy

    params, inputs = _avoidance_drive(700)
    assert len(inputs) == 700
    first, half = Wf5Driver(CarConfig()), len(inputs) // 2
    for scan, est in inputs[:half]:
        first.step(scan, params, est)
    second = Wf5Driver(CarConfig())
    second.state = copy.deepcopy(first.state)
    passed = 0
    for scan, est in inputs[half:]:
        a, b = first.step(scan, params, est), second.step(scan, params, est)
        assert (a.speed, a.steering, a.limited_by) == (b.speed, b.steering, b.limited_by)
        passed += "obstacle_pass" in a.debug
    assert passed > 0  # the second half includes passes, whose side the state carries
    first.reset()
    fresh = Wf5Driver(CarConfig())
    for scan, est in inputs[:50]:
        a, b = first.step(scan, params, est), fresh.step(scan, params, est)
        assert (a.speed, a.steering, a.limited_by) == (b.speed, b.steering, b.limited_by)


def test_speed_limit_labels_round_trip() -> None:
    from carctl.messages import DriveRequest, SpeedLimit, parse_limit

    req = DriveRequest(3.0, 0.1, 0.0, 3.0, SpeedLimit.CORNER, adjusted=SpeedAdjust.GRIP)
    assert req.limit_label == "corner+grip"
    assert parse_limit(req.limit_label) == (SpeedLimit.CORNER, SpeedAdjust.GRIP)
    both = SpeedAdjust.GRIP | SpeedAdjust.QL
    assert parse_limit("free_distance+grip+ql") == (SpeedLimit.FREE_DISTANCE, both)
    assert parse_limit("a term of another version") == (SpeedLimit.NONE, SpeedAdjust.NONE)
