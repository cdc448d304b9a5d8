"""The simulator's fast paths against what they replace: the clearance field and the
footprint checker against the exact test on every segment, the lap timer's skipping
against testing every gate on every move, the vehicle's multi-step advance against single
steps and against the states the model produced before it was rewritten, and crashes
against the times, positions and speeds today's checker recorded."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from carctl.config import Config
from carctl.messages import MotorCommand, MotorDemand
from carctl.params import LiveParams, ParamStore
from carctl.sim import geometry as geo
from carctl.sim.collision import ClearanceField, FootprintChecker, SegmentGrid, rectangle_hits
from carctl.sim.laptimer import LapTimer, segment_crosses
from carctl.sim.obstacles import auto_obstacles, parse_obstacles
from carctl.sim.track import Track, load_track
from carctl.sim.vehicle import Vehicle
from carctl.sim.world import World
from carctl.stack.fast import FastStack

CFG = Config()
HL, HW = CFG.car.length / 2, CFG.car.width / 2


@pytest.fixture(scope="module")
def seed_track() -> Track:
    return load_track("seed")


def _poses_near_walls(track: Track, n: int, seed: int) -> np.ndarray:
    """Poses along the track, many of them within a footprint of a wall."""
    rng = np.random.default_rng(seed)
    i = rng.integers(0, len(track.centerline), n)
    normal = np.column_stack((-track.tangents[i, 1], track.tangents[i, 0]))
    side = rng.uniform(-1.0, 1.0, n) * (track.width_left[i] + 0.3)
    xy = track.centerline[i] + normal * side[:, None]
    return np.column_stack((xy, rng.uniform(-math.pi, math.pi, n)))


def test_clearance_never_exceeds_the_distance_to_the_walls(seed_track: Track) -> None:
    field = ClearanceField(seed_track.wall_segments)
    poses = _poses_near_walls(seed_track, 3000, 1)
    exact = geo.point_segment_distance(poses[:, :2], seed_track.wall_segments)
    bound = np.array([field.lower_bound(x, y) for x, y, _ in poses])
    assert (bound <= exact).all()
    # ...and is close to it where it matters (within the cell's diagonal).
    close = exact < 1.0
    assert (exact[close] - bound[close] < 0.15).all()


def test_footprint_checker_agrees_with_the_exact_test_on_every_segment(
    seed_track: Track,
) -> None:
    boxes = [b.segments() for b in auto_obstacles(seed_track, 12, 3)]
    every = np.vstack([seed_track.wall_segments, *boxes])
    checker = FootprintChecker(
        SegmentGrid(seed_track.wall_segments),
        ClearanceField(seed_track.wall_segments),
        boxes,
        HL,
        HW,
    )
    poses = _poses_near_walls(seed_track, 4000, 2)
    got = [checker.hits(x, y, yaw) for x, y, yaw in poses]
    want = [rectangle_hits(every, x, y, yaw, HL, HW) for x, y, yaw in poses]
    assert got == want
    assert 0 < sum(want) < len(want)  # both kinds of pose were tried
    assert checker.exact_checks < len(poses)  # and the field answered some on its own


def _wandering_drive(track: Track, n: int) -> list[tuple[float, float, float]]:
    """Positions mostly forward along the track, sometimes back, with lateral noise and a
    few teleports (as learning's placements make)."""
    rng = np.random.default_rng(5)
    m = len(track.centerline)
    s_idx, out = 0.0, []
    for k in range(n):
        s_idx += rng.normal(6.0, 4.0)  # centerline samples are 5 cm apart
        if k % 4000 == 3999:
            s_idx += rng.uniform(0, m)
        p = track.centerline[int(s_idx) % m] + rng.normal(0.0, 0.3, 2)
        out.append((float(p[0]), float(p[1]), 0.01 * k))
    return out


def test_lap_timer_skipping_gates_counts_the_same_laps(seed_track: Track) -> None:
    """The timer reports the same laps and events as one that tests every gate on every
    move (what it did before it learnt to skip them far from any gate)."""
    fast, every = LapTimer(seed_track.gates()), LapTimer(seed_track.gates())
    crossings = 0
    prev = None
    for x, y, t in _wandering_drive(seed_track, 20000):
        if prev is not None:
            crossings += sum(segment_crosses(prev, (x, y), g)[0] != 0 for g in every.gates)
        prev = (x, y)
        every._clear = -math.inf  # never skip
        assert fast.update(x, y, t) == every.update(x, y, t)
    assert crossings > 100 and len(fast.laps) > 2
    assert fast.laps == every.laps


# The vehicle model's states under a scripted sequence of commands (sha256 of the repr of
# the states, and the last state in full): first recorded as the model computed them before
# its sub-steps were rewritten as one loop; recorded again when the actuation delay became
# exact (a sub-step cut where a command falls due; issue 26), which changed them.
VEHICLE_GOLDEN = {
    0.9: (
        "aa6dd04eacc8ae03f24404ff71f9ce274a9a2542051369b4229496ee373f7628",
        (
            9.360770033430567,
            3.2903728666324925,
            0.02864373325449021,
            0.573974417328337,
            -0.06569550134150942,
            -0.3729677911789272,
            -0.20944601528955908,
            False,
            -0.20660079628571637,
        ),
    ),
    0.4: (
        "16e273096c4db1c0e41f082d2f324aef7d83091fc8457db74e73f3a260b522e4",
        (
            9.374242449654076,
            3.0123274350146922,
            2.455157401470334,
            -1.0470644277686745,
            0.10600835788798282,
            0.5333949428801928,
            -0.20944601528955908,
            True,
            -0.16291956844431965,
        ),
    ),
}


def _scripted_states(mu: float, substeps: int) -> list[tuple[object, ...]]:
    car = CFG.car
    v = Vehicle(car, CFG.sim, mu)
    v.reset(1.0, -2.0, 0.3)
    plan = [
        (MotorCommand(servo=car.servo_center, erpm=car.speed_to_erpm(9.0)), 0.8),
        (MotorCommand(servo=car.steering_to_servo(0.35), erpm=car.speed_to_erpm(9.0)), 0.6),
        (
            MotorCommand(servo=car.steering_to_servo(-0.4), brake_current=car.max_brake_current),
            0.4,
        ),
        (MotorCommand(servo=car.steering_to_servo(0.1), erpm=car.speed_to_erpm(-2.0)), 0.5),
        (MotorCommand(servo=car.servo_center, brake_current=0.0), 0.3),
    ]

    def state() -> tuple[object, ...]:
        s = v.state
        return (s.x, s.y, s.yaw, s.vx, s.vy, s.yaw_rate, s.steering, s.sliding, s.ax)

    out = []
    for cmd, seconds in plan:
        for k in range(round(seconds / 0.01)):
            if k % 3 == 0:
                v.command(cmd)
            if substeps == 1:
                for _ in range(5):
                    v.step(0.002)
            else:
                v.advance(5, 0.002)
            out.append(state())
    v.set_drive(MotorDemand("current", 3.0))
    v.set_servo(0.7)
    v.advance(100, 0.002)
    v.set_drive(MotorDemand("coast"))
    v.advance(300, 0.0025)
    out.append(state())
    return out


@pytest.mark.parametrize("mu", [0.9, 0.4])
def test_vehicle_states_are_those_of_the_model_before_the_rewrite(mu: float) -> None:
    digest, last = VEHICLE_GOLDEN[mu]
    for substeps in (1, 5):  # single steps and a loop of five give the same bits
        states = _scripted_states(mu, substeps)
        assert states[-1] == last
        assert hashlib.sha256(repr(states).encode()).hexdigest() == digest


# Crashes recorded with the checker that tested every footprint exactly, before the
# clearance field: (driver, sets, obstacles, sim μ, seed) → (time, x, y, speed). Recorded
# again (with the clearance field, which had matched the exact checker to the bit) when
# the actuation delay became exact and moved them; the box case once more when WF5's
# braking terms began to plan with what a loaded turn leaves.
CRASHES = [
    (
        ("wf2", {"wf2_max_speed": 15.0, "wf2_min_speed": 5.0}, None, None, 0),
        (3.649999999999966, 12.093172168439606, 11.881275514314718, -5.479220799547634),
    ),
    (
        ("wf5", {}, "auto:6:1", None, 0),
        (2.7799999999999847, 11.73846853019484, 4.114483869368803, 3.774230094251267),
    ),
    (
        ("wf5", {"general.dynamic_friction": 1.4}, None, 0.5, 2),
        (1.8800000000000014, 9.502824339278504, -0.02317174208559005, 5.577184273344785),
    ),
    (
        ("wf5", {"general.dynamic_friction": 1.5}, None, 0.8, 4),
        (1.9900000000000015, 11.004561434979204, 1.3742392096259346, 6.47127785462025),
    ),
]


@pytest.mark.parametrize(("case", "want"), CRASHES)
def test_crashes_happen_where_and_when_the_exact_checker_had_them(
    seed_track: Track, case: tuple[object, ...], want: tuple[float, float, float, float]
) -> None:
    driver, sets, boxes, mu, seed = case
    assert isinstance(driver, str) and isinstance(sets, dict) and isinstance(seed, int)
    world = World(
        seed_track,
        CFG,
        parse_obstacles(boxes if isinstance(boxes, str) else None, seed_track),
        mu=mu if isinstance(mu, float) else None,
        seed=seed,
    )
    store = ParamStore(LiveParams().model_copy())
    store.update({"general.driver": driver, **sets})
    # The cases were recorded before the supervisor joined fast mode; its emergency stop
    # (off here) would brake some of them before the wall. The collision is under test.
    no_estop = CFG.model_copy(
        update={"safety": CFG.safety.model_copy(update={"emergency_stop": False})}
    )
    result = FastStack(world, no_estop, store).run(2, track_name=seed_track.name)
    assert result.ended == "crash" and world.crash is not None
    c = world.crash
    assert (c.time, c.x, c.y, c.speed) == want


def _reference_cast(segments: np.ndarray, x: float, y: float, yaw: float) -> np.ndarray:
    """The ray caster as it was before its cell index: every segment in range projected
    onto the beams it spans, nearest hit per beam (modulo and mask for the wrap)."""
    from carctl.sim.lidar import TWO_PI, LidarGeometry

    g = LidarGeometry()
    seg = segments[
        np.hypot(segments[:, 2] - segments[:, 0], segments[:, 3] - segments[:, 1]) > 1e-9
    ]
    p1, p2 = seg[:, :2], seg[:, 2:]
    origin = np.array([x, y])
    mid, half = 0.5 * (p1 + p2), 0.5 * np.hypot(*(p2 - p1).T)
    dm = mid - origin
    near = np.flatnonzero(np.hypot(dm[:, 0], dm[:, 1]) - half < g.range_max)
    ranges = np.full(g.n_beams, np.inf)
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    a, b = (p1[near] - origin) @ rot, (p2[near] - origin) @ rot
    ang_a = np.arctan2(a[:, 1], a[:, 0])
    span = (np.arctan2(b[:, 1], b[:, 0]) - ang_a + math.pi) % TWO_PI - math.pi
    k_lo = np.ceil((ang_a + np.minimum(span, 0.0) - g.angle_min) / g.angle_increment)
    k_hi = np.floor((ang_a + np.maximum(span, 0.0) - g.angle_min) / g.angle_increment)
    counts = np.maximum(k_hi.astype(np.int64) - k_lo.astype(np.int64) + 1, 0)
    seg_of = np.repeat(np.arange(len(near)), counts)
    k = np.arange(counts.sum()) - np.repeat(
        np.cumsum(counts) - counts - k_lo.astype(np.int64), counts
    )
    k %= g.steps_per_rev
    visible = k < g.n_beams
    k, seg_of = k[visible], seg_of[visible]
    e = b - a
    num = a[:, 0] * e[:, 1] - a[:, 1] * e[:, 0]
    beam = g.angle_min + np.arange(g.steps_per_rev) * g.angle_increment
    denom = np.cos(beam)[k] * e[seg_of, 1] - np.sin(beam)[k] * e[seg_of, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num[seg_of] / denom
    t[~(t > 0.0)] = np.inf
    np.minimum.at(ranges, k, t)
    ranges[(ranges > g.range_max) | (ranges < g.range_min)] = np.inf
    return ranges


@pytest.mark.parametrize("compiled", [False, True])
def test_ray_caster_gives_the_ranges_of_the_plain_cast_to_the_bit(
    seed_track: Track, compiled: bool
) -> None:
    """Walls and boxes, from poses along the track facing every way, with and without the
    compiled kernel: the same ranges as the plain cast over every segment."""
    from carctl.sim.lidar import RayCaster

    boxes = [b.segments() for b in auto_obstacles(seed_track, 20, 4)]
    segs = np.vstack([seed_track.wall_segments, *boxes])
    caster = RayCaster(segs, compiled=compiled)
    for x, y, yaw in _poses_near_walls(seed_track, 300, 7):
        want = _reference_cast(segs, x, y, yaw)
        got = caster.cast(x, y, yaw)
        assert np.array_equal(got, want)
