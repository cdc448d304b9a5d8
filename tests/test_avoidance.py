"""Obstacle avoidance: when the driver's way is blocked, which line, where to aim, how
fast — on constructed scenes, and in closed loop on the seed track."""

from __future__ import annotations

import math

import numpy as np
import pytest

from carctl.config import Config
from carctl.messages import FloatArray, Scan
from carctl.params import LiveParams, ParamStore
from carctl.pipeline.avoidance import (
    CLEARANCE,
    RETURN_SPACING,
    Pass,
    PassConfig,
    chord_block,
    plan_pass,
    resample,
    thin_returns,
    turning,
)
from carctl.pipeline.base import Driver, VehicleEstimate
from carctl.pipeline.physics import G
from carctl.pipeline.recognition import recognise, solid_voxels
from carctl.pipeline.registry import make_driver
from carctl.pipeline.wf5 import solid_points
from carctl.sim.obstacles import Box, parse_obstacles
from carctl.sim.track import load_track
from carctl.sim.world import World
from carctl.stack.fast import FastStack
from tests.recognition_scenes import box, points, segment
from tests.scangen import cast, polyline

CFG = Config()
WIDTH = CFG.car.width

RADIUS = WIDTH / 2 + CLEARANCE
CENTRE_X = np.arange(0.0, 8.01, 0.5)
CENTRE_Y = np.zeros_like(CENTRE_X)


def solids(
    *boxes: tuple[float, float, float, float], half: float = 1.0, centres: bool = False
) -> FloatArray:
    """The returns in the solid voxels (what WF5 gives the planner) of a straight track
    2·half wide with boxes (x0, y0, l, w); or those voxels' centres."""
    parts = [segment(-1.0, half, 9.0, half), segment(-1.0, -half, 9.0, -half)]
    parts += [box(*b) for b in boxes]
    pts = points(*parts)
    rec = recognise(pts, LiveParams())
    if centres:
        keep = solid_voxels(rec)
        return np.column_stack((rec.voxels.x[keep], rec.voxels.y[keep]))
    solid = solid_points(rec, pts)
    return np.column_stack((solid.x, solid.y))


def plan(
    sxy: FloatArray,
    target: tuple[float, float] = (1.5, 0.0),
    half: float = 1.0,
    keep: str = "",
    centre: FloatArray | None = None,
) -> Pass | None:
    """The planner on a straight centre line along x (or ``centre``, an (n, 2) array)."""
    cx, cy = (CENTRE_X, CENTRE_Y) if centre is None else (centre[:, 0], centre[:, 1])
    return plan_pass(
        cx,
        cy,
        sxy[:, 0],
        sxy[:, 1],
        target,
        PassConfig(
            mu=0.9,
            car_width=WIDTH,
            horizon=5.0,
            grip=0.75,
            stop_margin=0.45,
            half_width=half,
            front=0.0,
            keep=keep,
        ),
    )


def test_a_clear_way_changes_nothing() -> None:
    assert plan(solids()) is None
    assert plan(solids((3.0, 0.5, 0.3, 0.3))) is None  # beside the driver's line


def test_a_box_on_the_line_is_passed_through_the_middle_of_the_wider_gap() -> None:
    # A box from y = -0.35 to 0.15, 3 m ahead, next to the right wall's cluster (so the
    # chain files it under the wall): the labels do not matter, the voxels do.
    p = plan(solids((3.0, -0.35, 0.3, 0.5)))
    assert p is not None and p.side == "left"
    assert 2.7 < p.blocked_at < 3.1
    # The clear band of offsets runs from the box's edge + radius to the wall − radius.
    assert 0.15 + RADIUS - 0.1 < p.offset < 1.0 - RADIUS + 0.1
    assert p.offset == pytest.approx((0.15 + RADIUS + 0.975 - RADIUS) / 2, abs=0.1)
    assert p.target == pytest.approx((1.5, p.offset), abs=0.06)
    # The car on the centre line must move into the band, to its edge, not its middle.
    shift = 0.75 * 0.9 * G * p.blocked_at**2 / (4 * p.speed**2)  # 4 Δy v² / s² = a
    assert 0.15 + RADIUS - 0.1 < shift < 0.15 + RADIUS + 0.1 and shift < p.offset - 0.1


def test_mirror_image_passes_on_the_right() -> None:
    p = plan(solids((3.0, -0.15, 0.3, 0.5)))
    assert p is not None and p.side == "right" and p.offset < -0.2


def test_no_gap_for_the_car_means_stopping_before_the_box() -> None:
    # 0.3 m each side of a 1.4 m box on a 2 m track: the car (0.3 m + clearance) fits
    # nowhere; the speed lets it stop before the box, short of the margin.
    p = plan(solids((3.0, -0.7, 0.3, 1.4)))
    assert p is not None and p.side == "none"
    assert p.speed == pytest.approx(math.sqrt(2 * 0.9 * G * max(0.0, p.free - 0.45)), rel=0.3)
    assert p.free < 3.1


def test_lines_beyond_the_walls_are_never_candidates() -> None:
    # A wide-open field beyond the walls must not look like a way round.
    p = plan(solids((3.0, -0.7, 0.3, 1.4)), half=1.0)
    assert p is not None and abs(p.offset) <= 1.0 - RADIUS + 1e-9


def test_the_chord_to_the_target_counts_not_only_the_line_beyond() -> None:
    # A post between the car and a target far to the left: the line through the target
    # is clear, the way there is not.
    post = np.array([[1.0, 0.3]])
    assert chord_block(2.0, 0.6, post[:, 0], post[:, 1], RADIUS, 0.0) == pytest.approx(
        math.hypot(1.0, 0.3) * math.cos(math.atan2(0.3, 1.0) - math.atan2(0.6, 2.0)), abs=1e-6
    )
    assert chord_block(2.0, -0.6, post[:, 0], post[:, 1], RADIUS, 0.0) == math.inf
    behind = np.array([[-0.3, 0.0]])
    assert chord_block(2.0, 0.0, behind[:, 0], behind[:, 1], RADIUS, 0.0) == math.inf


def test_resampling_gives_unit_tangents_and_left_normals() -> None:
    t = np.linspace(0.0, math.pi / 2, 20)
    line = resample(3.0 * np.sin(t), 3.0 - 3.0 * np.cos(t), 10.0)  # a left bend, r = 3
    assert line is not None
    assert np.allclose(np.hypot(line.tx, line.ty), 1.0)
    assert np.allclose(np.diff(line.s), 0.1)
    # The normal points toward the bend's centre (0, 3), i.e. left.
    k = line.x.shape[0] // 2
    to_centre = np.array([0.0 - line.x[k], 3.0 - line.y[k]])
    assert float(to_centre @ np.array([line.nx[k], line.ny[k]])) > 2.9
    assert resample(np.array([0.0]), np.array([0.0]), 5.0) is None


def test_wf5_steers_for_the_gap_and_names_the_obstacle_term() -> None:
    segments = np.vstack(
        (
            polyline([(-1.0, 1.0), (12.0, 1.0)]),
            polyline([(-1.0, -1.0), (12.0, -1.0)]),
            polyline([(2.5, -0.4), (2.8, -0.4), (2.8, 0.1), (2.5, 0.1), (2.5, -0.4)]),
        )
    )
    estimate = VehicleEstimate(speed=4.0, steering=0.0)
    store = ParamStore()
    plain = make_driver("wf5", CFG.car).step(cast(segments), store.current, estimate)
    store.set("wall_following.use_obstacle_avoidance", True)
    req = make_driver("wf5", CFG.car).step(cast(segments), store.current, estimate)
    assert req.debug is not None and req.debug["obstacle_pass"]["side"] == "left"
    assert req.steering > plain.steering + 0.02  # toward the wider gap, on the left


@pytest.mark.parametrize("seed", [3, 5])
def test_closed_loop_passes_boxes_on_the_seed_track(seed: int) -> None:
    track = load_track("seed")
    boxes = parse_obstacles(f"auto:4:{seed}", track)
    store = ParamStore()
    store.set("wall_following.use_obstacle_avoidance", True)
    world = World(track, CFG, obstacles=boxes, seed=0)
    result = FastStack(world, CFG, store).run(1, track_name="seed")
    assert result.completed == 1 and result.crashes == 0
    assert result.safety_trips["count"] == 0  # passed with the supervisor watching


def test_boxes_in_a_row_on_both_sides_and_past_a_curve_entry() -> None:
    """Four boxes 2.5 m apart, alternating sides, the last two past the first curve's
    entry (8 m from the start): plain WF5 does not get through (it hits a box, or the
    emergency stop halts it at one), avoidance passes them all."""
    track = load_track("seed")
    start = World(track, CFG, seed=0).state
    s0, _ = track.progress(start.x, start.y)

    def box_at(ds: float, offset: float) -> Box:
        p, t = track.point_at(s0 + ds)
        c = p + offset * np.array([-t[1], t[0]])
        return Box(float(c[0]), float(c[1]), 0.5, 0.3, float(np.arctan2(t[1], t[0])))

    boxes = [box_at(3.0, 0.3), box_at(5.5, -0.3), box_at(8.0, 0.3), box_at(10.5, -0.2)]
    results = []
    for avoid in (False, True):
        store = ParamStore()
        store.set("wall_following.use_obstacle_avoidance", avoid)
        world = World(track, CFG, obstacles=boxes, seed=0)
        results.append(FastStack(world, CFG, store).run(1, track_name="seed"))
    plain, avoiding = results
    assert plain.completed == 0 and plain.distance_m < 10.0
    assert plain.crashes == 1 or plain.safety_trips["count"] >= 1
    assert avoiding.completed == 1 and avoiding.crashes == 0


def test_a_pass_keeps_its_side_past_a_box_in_the_middle() -> None:
    # A box a little right of the centre: the left gap is the nearer, unless the car is
    # already passing on the right.
    sxy = solids((3.0, -0.2, 0.3, 0.36))
    assert (p := plan(sxy)) is not None and p.side == "left"
    assert (p := plan(sxy, keep="left")) is not None and p.side == "left"
    kept = plan(sxy, keep="right")
    assert kept is not None and kept.side == "right" and kept.offset < -0.2
    # A side with no gap is no side to keep.
    wall_to_wall = solids((3.0, -1.0, 0.3, 1.3))
    assert (p := plan(wall_to_wall, keep="right")) is not None and p.side == "left"


def _box_scan(y0: float, stamp: float) -> Scan:
    """A straight 2 m track, a 0.3 x 0.45 m box from y0 leftward 4 m ahead."""
    return cast(
        np.vstack(
            (
                polyline([(-1.0, 1.0), (12.0, 1.0)]),
                polyline([(-1.0, -1.0), (12.0, -1.0)]),
                polyline([(4.0, y0), (4.3, y0), (4.3, y0 + 0.45), (4.0, y0 + 0.45), (4.0, y0)]),
            )
        ),
        stamp=stamp,
    )


def test_wf5_keeps_passing_on_the_side_it_chose() -> None:
    # The box seen a few centimetres further left on the next scan (voxels, beams) makes
    # the right gap the nearer; the car, already moving left, stays left.
    store = ParamStore()
    store.set("wall_following.use_obstacle_avoidance", True)
    driver = make_driver("wf5", CFG.car)
    estimate = VehicleEstimate(speed=4.0, steering=0.0)

    def side(d: Driver, y0: float, stamp: float) -> str:
        req = d.step(_box_scan(y0, stamp), store.current, estimate)
        assert req.debug is not None and "obstacle_pass" in req.debug
        return str(req.debug["obstacle_pass"]["side"])

    assert side(driver, -0.3, 0.0) == "left"
    assert side(make_driver("wf5", CFG.car), -0.15, 0.025) == "right"  # a fresh driver
    assert side(driver, -0.15, 0.025) == "left"
    assert side(driver, -0.15, 2.0) == "right"  # a pass long over is forgotten


def test_a_car_already_in_the_gap_is_not_slowed_to_reach_its_middle() -> None:
    # The track's centre at y = -0.5, a box across it; the car sits 0.5 left of the centre,
    # inside the left gap (0.15 + radius .. 1 - radius), its own target still on the centre.
    parts = [
        segment(-1.0, 0.5, 9.0, 0.5),
        segment(-1.0, -1.5, 9.0, -1.5),
        box(3.0, -0.85, 0.3, 0.5),
    ]
    pts = points(*parts)
    solid = solid_points(recognise(pts, LiveParams()), pts)
    p = plan_pass(
        CENTRE_X,
        CENTRE_Y - 0.5,
        solid.x,
        solid.y,
        (1.5, -0.5),
        PassConfig(
            mu=0.9,
            car_width=WIDTH,
            horizon=5.0,
            grip=0.75,
            stop_margin=0.45,
            half_width=1.0,
            front=0.0,
        ),
    )
    assert p is not None and p.side == "left" and p.speed == math.inf


def test_with_no_way_past_the_car_brakes_toward_the_side_it_was_passing_on() -> None:
    # Two boxes, 0.3 m from the walls, overlapping across the centre, the left one farther:
    # no line for the car. Braking, it aims at the line blocked farthest on the side of the
    # pass it was making, not at the other side's (a box in a corner, half seen, opens and
    # closes a gap from scan to scan; swerving to the other side each time ends in it).
    sxy = solids((3.0, -0.7, 0.3, 0.8), (3.6, -0.1, 0.3, 0.8))
    free = plan(sxy)
    assert free is not None and free.side == "none" and free.offset > 0.1
    for keep, sign in (("left", 1.0), ("right", -1.0)):
        p = plan(sxy, keep=keep)
        assert p is not None and p.side == "none" and sign * p.offset > 0.1
        room = max(0.0, min(p.free, p.blocked_at) - 0.45)
        assert p.speed == pytest.approx(math.sqrt(2 * 0.9 * G * room))  # stops short
    assert p.free < free.free  # the right side is blocked sooner, and kept all the same


def test_the_gap_beside_a_box_needs_the_track_width_not_an_underestimate() -> None:
    # A 1.4 m track, a box from 0.3 m right of the centre to the centre: the left gap is
    # 0.7 m, ample for the car. A width estimate of 0.76 m (what a corner's inner-wall
    # circle gives) leaves no candidate in it; the track's own width does.
    sxy = solids((3.0, -0.3, 0.3, 0.3), half=0.7)
    narrow = plan(sxy, half=0.38)
    assert narrow is not None and narrow.side == "none"
    p = plan(sxy, half=0.7)
    assert p is not None and p.side == "left" and 0.3 < p.offset < 0.7 - RADIUS + 1e-9


def test_lines_are_checked_against_the_returns_not_the_voxel_centres() -> None:
    # A box whose left face is at y = -0.151, the driver's line at -0.01: the car's right
    # side (-0.16) would scrape the face. The face's returns fall into voxels centred at
    # y = -0.225, 0.215 m from the line: clear of the centres by half the car plus 5 cm.
    # The returns themselves block the line, which moves the car left of the face.
    assert plan(solids((3.0, -0.6, 0.3, 0.449), centres=True), target=(1.5, -0.01)) is None
    p = plan(solids((3.0, -0.6, 0.3, 0.449)), target=(1.5, -0.01))
    assert p is not None and p.side == "left" and p.offset - WIDTH / 2 > -0.151 + CLEARANCE


def test_thinned_returns_keep_one_per_spacing_of_surface_and_pass_the_same_way() -> None:
    # A wall sampled every 5 mm, a gap, another wall: one return per 4 cm walked, the
    # first of each, and the first after the gap.
    x = np.concatenate((np.arange(0.0, 1.0, 0.005), np.arange(2.0, 2.2, 0.005)))
    y = np.zeros_like(x)
    keep = thin_returns(x, y, 0.04)
    kept = x[keep]
    assert kept[0] == 0.0 and bool(np.isclose(kept, 2.0).any())
    gaps = np.diff(kept)
    assert float(gaps[gaps < 0.5].max()) <= 0.04 + 0.005 + 1e-9
    assert 30 <= int(keep.sum()) <= 35
    assert thin_returns(np.zeros(1), np.zeros(1), 0.04).tolist() == [True]
    # The planner decides the same on a box scene with every return or the thinned ones.
    sxy = solids((3.0, -0.35, 0.3, 0.5))
    thin = thin_returns(sxy[:, 0], sxy[:, 1], RETURN_SPACING)
    assert int(thin.sum()) < sxy.shape[0] // 2
    full, thinned = plan(sxy), plan(sxy[thin])
    assert full is not None and thinned is not None and full.side == thinned.side
    assert thinned.offset == pytest.approx(full.offset, abs=0.03)
    assert thinned.blocked_at == pytest.approx(full.blocked_at, abs=0.1)


def _arc_line(radius: float, length: float = 4.0) -> FloatArray:
    """A centre line bending left with ``radius`` from the car, every 0.5 m."""
    phi = np.arange(0.0, length / radius, 0.5 / radius)
    return np.column_stack((radius * np.sin(phi), radius * (1.0 - np.cos(phi))))


def test_turning_is_the_shifted_lines_signed_curvature() -> None:
    c = _arc_line(5.0)
    line = resample(c[:, 0], c[:, 1], 4.0)
    assert line is not None
    mid = slice(10, -10)  # away from the ends, where the heading is one-sided
    assert turning(line, 0.0)[mid] == pytest.approx(0.2, rel=0.05)
    assert turning(line, 1.0)[mid] == pytest.approx(0.25, rel=0.05)  # inside: R 4
    assert turning(line, -1.0)[mid] == pytest.approx(1 / 6, rel=0.05)  # outside: R 6
    mirrored = resample(c[:, 0], -c[:, 1], 4.0)
    assert mirrored is not None and turning(mirrored, 0.0)[mid] == pytest.approx(-0.2, rel=0.05)


def test_turning_is_continuous_where_a_line_heads_backward_across_pi() -> None:
    # The same left bend turned to start heading backward, just short of π: its headings
    # cross ±π, where a difference of the wrapped headings would be a 2π spike.
    c = _arc_line(5.0)
    turn = math.pi - 0.2
    cos, sin = math.cos(turn), math.sin(turn)
    back = resample(cos * c[:, 0] - sin * c[:, 1], sin * c[:, 0] + cos * c[:, 1], 4.0)
    assert back is not None
    heading = np.arctan2(back.ty, back.tx)
    assert float(np.abs(np.diff(heading)).max()) > math.pi  # the jump is there
    mid = slice(10, -10)
    assert turning(back, 0.0)[mid] == pytest.approx(0.2, rel=0.05)


def test_a_pass_on_a_bends_inside_is_slower_than_one_outside() -> None:
    # A left bend of radius 4 m, 2.4 m wide, a box across its middle from 0.3 m right to
    # 0.3 m left of the centre, 2.5 m ahead: either gap is wide enough. Moving to the
    # inside adds the move's arc to the bend's; moving out takes it off.
    r, half = 4.0, 1.2
    c = _arc_line(r, 6.0)
    phi = np.linspace(0.0, 6.0 / r, 400)
    walls = [
        np.column_stack(((r + s * half) * np.sin(phi), r - (r + s * half) * np.cos(phi)))
        for s in (-1.0, 1.0)
    ]
    a = 2.5 / r
    box = [
        (r + d) * np.array([np.sin(a), 0.0]) + np.array([0.0, r - (r + d) * np.cos(a)])
        for d in np.linspace(-0.3, 0.3, 25)
    ]
    sxy = np.vstack([*walls, np.array(box)])

    def pass_on(keep: str) -> Pass:
        p = plan(sxy, target=(1.0, 0.12), half=half, keep=keep, centre=c)
        assert p is not None and p.side == keep
        return p

    inside, outside = pass_on("left"), pass_on("right")
    assert inside.offset > 0.3 and outside.offset < -0.3
    assert inside.speed < outside.speed
    # The inside pass: no faster than the bend at its offset plus the move allows.
    lateral = 0.75 * 0.9 * G
    assert inside.speed <= math.sqrt(lateral / (1.0 / (r - inside.offset))) + 1e-6
