from __future__ import annotations

import numpy as np

from carctl.params import LiveParams, WallDetectionParams
from carctl.pipeline.points import Points
from carctl.pipeline.recognition import Recognition, recognise
from carctl.pipeline.timing import RecordingProbe
from carctl.pipeline.voxels import empty_voxels
from carctl.pipeline.walldetect import (
    ROLE_LEFT,
    ROLE_NOISE,
    ROLE_OBSTACLE,
    ROLE_ON_WALL,
    ROLE_OUTSIDE,
    ROLE_RIGHT,
    ROLE_WALL_PIECE,
    detect_walls,
)
from tests.recognition_scenes import box, corridor, points, segment

DEFAULT = LiveParams()


def _with(**wall: object) -> LiveParams:
    return DEFAULT.model_copy(
        update={"wall_detection": DEFAULT.wall_detection.model_copy(update=wall)}
    )


def _run(pts: Points, params: LiveParams = DEFAULT) -> Recognition:
    return recognise(pts, params)


def _gap_scene() -> Points:
    # Left wall broken by a 1.5 m gap (wider than eps): DBSCAN sees two clusters.
    return points(
        segment(-1.0, 1.0, 3.0, 1.0), segment(4.5, 1.0, 5.5, 1.0), segment(-1.0, -1.0, 8.0, -1.0)
    )


def test_corridor_has_two_straight_walls_and_nothing_else() -> None:
    r = _run(corridor())
    assert r.clusters.n_clusters == 2
    assert r.left.n > 20 and r.right.n > 20
    assert np.allclose(r.left.y, 0.975) and np.allclose(r.right.y, -0.975)
    assert r.left.circle.r > 100.0 and r.right.circle.r > 100.0
    assert r.obstacles == ()
    assert set(np.unique(r.detection.roles).tolist()) == {ROLE_LEFT, ROLE_RIGHT}


def test_walls_are_ordered_by_angle() -> None:
    r = _run(corridor())
    for wall in (r.left, r.right):
        angles = np.arctan2(wall.y, wall.x)
        assert (np.diff(angles) >= 0.0).all()


def test_circle_prediction_joins_a_wall_broken_by_a_gap() -> None:
    r = _run(_gap_scene())
    assert r.clusters.n_clusters == 3
    assert float(r.left.x.max()) > 5.0  # the piece beyond the gap is part of the left wall
    assert r.obstacles == ()


def test_without_prediction_the_far_piece_is_an_obstacle() -> None:
    r = _run(
        _gap_scene(), _with(use_prediction_for_walls=False, use_prediction_for_obstacles=False)
    )
    assert float(r.left.x.max()) < 3.5
    assert len(r.obstacles) == 1
    ob = r.obstacles[0]
    assert 4.3 < ob.x_min < ob.x_max < 5.8 and abs(ob.cy - 1.0) < 0.1


def test_prediction_for_obstacles_only_ignores_the_piece() -> None:
    r = _run(_gap_scene(), _with(use_prediction_for_walls=False))
    assert r.obstacles == ()
    assert float(r.left.x.max()) < 3.5
    assert (r.detection.roles == ROLE_ON_WALL).sum() >= 3


def test_obstacle_in_the_corridor() -> None:
    r = _run(
        points(
            segment(-1.0, 1.0, 8.0, 1.0), segment(-1.0, -1.0, 8.0, -1.0), box(3.0, 0.05, 0.5, 0.3)
        )
    )
    assert len(r.obstacles) == 1
    ob = r.obstacles[0]
    assert 2.8 < ob.x_min < 3.1 and -0.01 < ob.y_min < 0.2 and ob.y_max < 0.46
    assert np.allclose(r.left.y, 0.975) and np.allclose(r.right.y, -0.975)
    assert (r.detection.roles == ROLE_OBSTACLE).sum() == ob.x.shape[0]


def test_obstacle_touching_a_wall_is_split_off_it() -> None:
    scene = points(
        segment(-1.0, 1.0, 8.0, 1.0), segment(-1.0, -1.0, 8.0, -1.0), box(3.0, 0.6, 0.5, 0.4)
    )
    r = _run(scene)
    assert len(r.obstacles) == 1
    ob = r.obstacles[0]
    assert abs(ob.y_min - 0.6) < 0.1 and 2.9 < ob.x_min < 3.1 and 3.4 < ob.x_max < 3.6
    assert np.allclose(r.left.y, 0.975)  # the wall keeps only wall voxels ...
    assert r.left.circle.r > 100.0  # ... and its straight circle
    assert float(r.left.x.max()) > 5.0  # the wall beyond the box's shadow still joined
    # Switched off, the box stays part of the wall.
    merged = _run(scene, _with(obstacle_wall_distance=0.0))
    assert merged.obstacles == () and float(merged.left.y.min()) < 0.7


def test_a_corner_is_not_an_obstacle() -> None:
    # A right turn ahead: the outer (left) wall is an L whose both legs the car sees.
    scene = points(
        segment(-1.0, 1.0, 6.0, 1.0),
        segment(6.0, 1.0, 6.0, -6.0),
        segment(-1.0, -1.0, 4.0, -1.0),
        segment(4.0, -1.0, 4.0, -6.0),
    )
    r = _run(scene)
    assert r.obstacles == ()
    assert float(r.left.y.min()) < 0.0  # the far leg belongs to the left wall
    assert r.right.n > 10


def test_curve_gives_concentric_walls() -> None:
    t = np.linspace(-0.3, 1.6, 400)
    outer = np.column_stack((4.0 * np.sin(t), -3.0 + 4.0 * np.cos(t)))
    inner = np.column_stack((2.0 * np.sin(t), -3.0 + 2.0 * np.cos(t)))
    r = _run(points(outer, inner))
    assert r.obstacles == ()
    assert abs(r.left.circle.r - 4.0) < 0.2 and abs(r.right.circle.r - 2.0) < 0.2
    assert abs(r.left.circle.cy + 3.0) < 0.2 and abs(r.right.circle.cy + 3.0) < 0.2


def test_only_one_wall_visible() -> None:
    r = _run(points(segment(-1.0, -1.0, 8.0, -1.0)))
    assert r.left.n == 0 and not r.left.circle.valid
    assert r.right.n > 20 and r.right.circle.valid
    assert r.obstacles == ()


def test_noise_only_gives_nothing() -> None:
    rng = np.random.default_rng(7)
    r = _run(points(rng.uniform(-10.0, 10.0, (15, 2))))
    assert r.clusters.n_clusters == 0
    assert r.left.n == 0 and r.right.n == 0 and r.obstacles == ()
    assert (r.detection.roles == ROLE_NOISE).all()


def test_no_points() -> None:
    r = _run(points())
    assert r.voxels.n == 0 and r.left.n == 0 and r.right.n == 0 and r.obstacles == ()


def test_too_big_for_an_obstacle_is_a_wall_piece() -> None:
    scene = points(
        segment(-1.0, 1.0, 8.0, 1.0), segment(-1.0, -1.0, 8.0, -1.0), segment(4.5, -0.3, 6.5, 0.3)
    )
    r = _run(scene)
    assert r.obstacles == ()
    assert (r.detection.roles == ROLE_WALL_PIECE).sum() >= 5
    relaxed = _run(scene, _with(max_obstacle_size=3.0))
    assert len(relaxed.obstacles) == 1


def test_confidence_and_score_rules() -> None:
    # A piece across the middle of the track is equally near both circles: L == R gives
    # confidence 0, so it joins neither wall and stays an obstacle.
    piece = segment(5.0, -0.3, 5.0, 0.3)
    scene = points(segment(-1.0, 1.0, 8.0, 1.0), segment(-1.0, -1.0, 8.0, -1.0), piece)
    r = _run(scene, _with(distance_from_circle_threshold=1.5))
    assert len(r.obstacles) == 1 and abs(r.obstacles[0].cy) < 0.1
    # The wall piece beyond a gap needs enough voxels on the circle and enough confidence.
    assert _run(_gap_scene(), _with(regression_minimum_score=10)).obstacles != ()
    assert _run(_gap_scene(), _with(minimum_confidence=10.0)).obstacles != ()


def test_eps_tiny_and_huge() -> None:
    tiny = DEFAULT.model_copy(
        update={"clustering": DEFAULT.clustering.model_copy(update={"cluster_epsilon": 0.01})}
    )
    r = _run(corridor(), tiny)
    assert r.clusters.n_clusters == 0 and r.left.n == 0 and r.right.n == 0
    # Without clusters nothing is a wall; only dense scraps of it can be small objects.
    off = tiny.model_copy(
        update={
            "wall_detection": DEFAULT.wall_detection.model_copy(
                update={"small_object_min_returns": 0}
            )
        }
    )
    assert _run(corridor(), off).obstacles == ()
    huge = DEFAULT.model_copy(
        update={"clustering": DEFAULT.clustering.model_copy(update={"cluster_epsilon": 10.0})}
    )
    r = _run(corridor(), huge)
    # Everything is one cluster: it is the left wall (the right side has no other cluster).
    assert r.clusters.n_clusters == 1
    assert r.left.n + r.right.n == r.voxels.n and min(r.left.n, r.right.n) == 0


def test_detect_walls_on_empty_input() -> None:
    d = detect_walls(empty_voxels(0.1), np.empty(0, dtype=np.int64), WallDetectionParams())
    assert d.left.n == 0 and d.right.n == 0 and d.obstacles == () and d.roles.shape == (0,)


def test_probe_sees_every_stage_and_hud_payload_is_plain() -> None:
    probe = RecordingProbe()
    r = recognise(corridor(), DEFAULT, probe)
    assert set(probe.samples) == {"voxels", "clusters", "walls"}
    hud = r.hud()
    n = r.voxels.n
    for key in ("x", "y", "score", "cluster", "role"):
        assert len(hud[key]) == n  # type: ignore[arg-type]
    assert hud["left_circle"] is not None


def test_clutter_on_a_simulator_scan_makes_no_phantom_obstacles() -> None:
    from carctl.config import Config
    from carctl.messages import Scan
    from carctl.pipeline.points import scan_to_points
    from carctl.sim.clutter import Clutter
    from carctl.sim.track import load_track
    from carctl.sim.world import World

    world = World(load_track("seed"), Config(), seed=0)
    scan = world.scan()
    clean = recognise(scan_to_points(scan, 240.0, 30.0), DEFAULT)
    for seed in range(10):
        clutter = Clutter(np.random.default_rng(seed), spurious=0.02, dropout=0.05)
        ranges = clutter.apply(scan.ranges, scan.angles, world.lidar_pose())
        noisy = Scan(ranges, scan.angle_min, scan.angle_increment, scan.stamp)
        r = recognise(scan_to_points(noisy, 240.0, 30.0), DEFAULT)
        assert r.obstacles == ()
        assert r.left.n > 0.7 * clean.left.n and r.right.n > 0.7 * clean.right.n
        assert abs(r.right.circle.r - clean.right.circle.r) < 0.25 * clean.right.circle.r


def test_something_seen_through_a_gap_in_a_wall_is_outside_not_an_obstacle() -> None:
    # A reflective or missing section of the left wall (x 3..4.5) shows a box behind it.
    behind = box(5.0, 1.6, 0.5, 0.3)
    scene = points(
        segment(-1.0, 1.0, 3.0, 1.0),
        segment(4.5, 1.0, 8.0, 1.0),
        segment(-1.0, -1.0, 8.0, -1.0),
        behind,
    )
    r = _run(scene)
    assert r.obstacles == ()
    assert (r.detection.roles == ROLE_OUTSIDE).sum() >= 2
    assert float(r.left.x.max()) > 7.0  # the wall beyond the gap still joined


def test_obstacle_just_past_the_end_of_a_wall_is_kept() -> None:
    # The left wall ends at x = 3 (a left turn opens); a box on the track beyond it,
    # at a bearing the wall does not cover, is a real obstacle.
    scene = points(
        segment(-1.0, 1.0, 3.0, 1.0),
        segment(-1.0, -1.0, 8.0, -1.0),
        box(4.0, 0.4, 0.5, 0.3),
    )
    r = _run(scene)
    assert len(r.obstacles) == 1 and 3.85 < r.obstacles[0].x_min < 4.1


def test_a_box_face_too_small_for_a_cluster_is_still_an_obstacle() -> None:
    # A 0.3 m box face square-on in the middle of the track, 5 m ahead: two 0.15 m voxels,
    # fewer than DBSCAN's three, but each holds several returns.
    scene = points(
        segment(-1.0, 1.1, 9.0, 1.1), segment(-1.0, -1.1, 9.0, -1.1), box(5.0, -0.15, 0.5, 0.3)
    )
    r = _run(scene)
    assert len(r.obstacles) == 1
    ob = r.obstacles[0]
    assert 4.8 < ob.x_min < 5.1 and abs(ob.cy) < 0.1
    assert r.left.n > 20 and r.right.n > 20  # the walls are untouched
    # DBSCAN alone leaves the face as noise: the car would not see the box.
    off = _run(scene, _with(small_object_min_returns=0))
    assert off.obstacles == ()
    assert (off.detection.roles == ROLE_NOISE).sum() >= 1


def test_single_stray_returns_do_not_make_small_objects() -> None:
    # Lone returns in the track, each in a voxel of its own: specks, not objects.
    strays = np.array([[3.0, 0.2], [3.3, -0.1], [6.0, 0.4]])
    scene = points(segment(-1.0, 1.1, 9.0, 1.1), segment(-1.0, -1.1, 9.0, -1.1), strays)
    r = _run(
        scene,
        DEFAULT.model_copy(
            update={"boxing": DEFAULT.boxing.model_copy(update={"lidar_point_percentage": 1.0})}
        ),
    )
    assert r.obstacles == ()


def test_at_a_hairpin_apex_the_inner_wall_beside_the_car_is_the_right_wall() -> None:
    # A right hairpin seen from its apex: the inner wall ends just behind the LiDAR and
    # turns away right; ahead on the right lies nothing but the outer wall, which wraps
    # round in front and is the left wall.
    scene = points(
        segment(-2.0, 1.1, 2.0, 1.1),
        segment(2.0, 1.1, 2.0, -8.0),
        segment(-3.0, -1.1, -0.1, -1.1),
        segment(-0.1, -1.1, -0.1, -8.0),
    )
    r = _run(scene)
    assert r.left.n > 20 and float(r.left.x.max()) > 1.8  # the outer wall, round the front
    assert r.right.n > 10
    assert float(r.right.x.max()) < 0.0 and float(r.right.y.min()) < -2.0  # the inner wall
