"""The race driver's stages: scan matching, loop closure, raceline, tracking, fallback,
map files."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from carctl.cli import main
from carctl.config import Config
from carctl.errors import UsageError
from carctl.maps.mapfile import MapFileError, decode, encode, load_map, save_map
from carctl.params import ParamStore
from carctl.pipeline import geometry as geo
from carctl.pipeline.race import se2
from carctl.pipeline.race.driver import Phase, RaceDriver
from carctl.pipeline.race.gridmap import Occupancy
from carctl.pipeline.race.posegraph import Edge, optimise
from carctl.pipeline.race.pursuit import PursuitGains, Tracker
from carctl.pipeline.race.raceline import Corridor, Raceline, plan_raceline, plan_speeds
from carctl.pipeline.race.racemap import RaceMap
from carctl.pipeline.race.scanmatch import CloudReference, align, scan_normals
from carctl.pipeline.speed_profile import CarLimits
from carctl.sim.track import load_track
from carctl.sim.world import World
from carctl.stack.fast import FastStack

CFG = Config()
G = 9.81
LIMITS = CarLimits(top_speed=50.0, motor_accel=50.0, brake_decel=50.0, rolling=0.0, drag=0.0)


def room_scan(pose: np.ndarray) -> np.ndarray:
    """Sensor-frame returns of a 10 m × 6 m room with a pillar, seen from ``pose``."""
    walls = [(0, -4.0), (0, 6.0), (1, -3.0), (1, 3.0)]
    out = []
    for a in np.linspace(-2.3, 2.3, 540):
        th = pose[2] + a
        d = np.array([math.cos(th), math.sin(th)])
        ts = [(v - pose[k]) / d[k] for k, v in walls if abs(d[k]) > 1e-9]
        r = min(t for t in ts if t > 0)
        # A 0.4 m square pillar at (3, 1.5) breaks the room's symmetry.
        for t in np.arange(0.05, r, 0.01):
            p = pose[:2] + t * d
            if abs(p[0] - 3.0) < 0.2 and abs(p[1] - 1.5) < 0.2:
                r = t
                break
        out.append([r * math.cos(a), r * math.sin(a)])
    return np.array(out)


def test_scan_matching_recovers_a_known_offset() -> None:
    a = se2.pose(0.0, 0.0, 0.0)
    b = se2.pose(0.3, 0.05, 0.04)
    ref_pts = room_scan(a)
    normals, ok = scan_normals(ref_pts)
    ref = CloudReference(ref_pts[ok], normals[ok])
    for offset in ([0.1, -0.08, 0.0], [0.0, 0.0, 0.05], [-0.12, 0.1, -0.04]):
        m = align(room_scan(b), ref, b + np.array(offset))
        err = se2.between(b, m.pose)
        assert math.hypot(err[0], err[1]) < 0.01
        assert abs(math.degrees(err[2])) < 0.2
        assert m.inliers > 0.9


def test_loop_closure_spreads_a_synthetic_drift() -> None:
    # A 40-node circle; odometry edges each turn 1 % too far, the loop edge is exact.
    n, radius = 40, 5.0
    step = 2 * math.pi / n
    truth = np.array(
        [
            [radius * math.sin(k * step), radius - radius * math.cos(k * step), k * step]
            for k in range(n)
        ]
    )
    chord = se2.between(truth[0], truth[1])
    drifted = chord.copy()
    drifted[2] *= 1.01
    poses = [truth[0]]
    edges = []
    for k in range(1, n):
        poses.append(se2.compose(poses[-1], drifted))
        edges.append(Edge(k - 1, k, drifted))
    edges.append(Edge(0, n - 1, se2.between(truth[0], truth[n - 1])))
    guess = np.array(poses)
    before = np.abs(guess[:, :2] - truth[:, :2]).max()
    fixed = optimise(guess, edges)
    after = np.abs(fixed[:, :2] - truth[:, :2]).max()
    assert before > 0.3
    assert after < 0.05


def ring(r_mid: float, half_width: float, n: int = 2000) -> Corridor:
    t = np.linspace(0, 2 * math.pi, n, endpoint=False)
    center = np.column_stack((r_mid * np.cos(t), r_mid * np.sin(t)))
    w = np.full(n, half_width)
    return Corridor(center, w, w)


def test_raceline_on_a_circle_runs_at_the_outer_bound() -> None:
    # CCW ring: the left side is the inside; the least curvature is the largest circle.
    corridor = ring(10.0, 1.0)
    line = plan_raceline(corridor, 0.25, 0.9, LIMITS)
    radius = np.hypot(line.path[:, 0], line.path[:, 1])
    assert np.allclose(radius, 10.75, atol=0.02)
    assert np.allclose(line.v, math.sqrt(0.9 * G * 10.75), rtol=0.01)


def oval(straight: float, r: float, half_width: float) -> Corridor:
    pts = []
    for x in np.arange(0, straight, 0.05):
        pts.append([x, -r])
    for t in np.arange(-math.pi / 2, math.pi / 2, 0.05 / r):
        pts.append([straight + r * math.cos(t), r * math.sin(t)])
    for x in np.arange(straight, 0, -0.05):
        pts.append([x, r])
    for t in np.arange(math.pi / 2, 3 * math.pi / 2, 0.05 / r):
        pts.append([r * math.cos(t), r * math.sin(t)])
    center = geo.resample_loop(np.array(pts), 0.05)
    w = np.full(len(center), half_width)
    return Corridor(center, w, w)


def test_raceline_on_an_oval_cuts_the_bends_and_holds_the_friction_limit() -> None:
    corridor = oval(20.0, 5.0, 1.0)
    limits = CarLimits(top_speed=10.0, motor_accel=7.0, brake_decel=10.0, rolling=0.2, drag=0.02)
    line = plan_raceline(corridor, 0.25, 0.9, limits)
    centre = plan_speeds(corridor.center, 0.9, limits)
    assert np.abs(line.kappa).max() < np.abs(centre.kappa).max()
    # Inside the bounds less the margin everywhere.
    d = geo.NearestPolyline(corridor.center).distance(line.path)
    assert d.max() <= 0.75 + 0.02
    # The bends are wider than the centre's 5 m: the line spreads their turn onto the straights.
    assert 1.0 / np.abs(line.kappa).max() > 5.1
    # Nowhere faster than the corner limit of its own curvature.
    v_limit = np.sqrt(0.9 * G / np.maximum(np.abs(line.kappa), 1e-9))
    assert (line.v <= v_limit + 1e-6).all()


def straight_line(length: float = 50.0, v: float = 5.0) -> Raceline:
    x = np.arange(0, length, 0.05)
    path = np.column_stack((x, np.zeros_like(x)))
    # Closed back along a far-away return leg the test never reaches.
    back = np.column_stack((x[::-1], np.full_like(x, 40.0)))
    loop = np.vstack((path, back))
    return Raceline(loop, np.zeros(len(loop)), np.full(len(loop), v), 0.05, 0.9)


def test_controller_steers_back_onto_a_straight() -> None:
    tracker = Tracker(straight_line(), CFG.car.wheelbase)
    left = tracker.command(se2.pose(5.0, 0.3, 0.0), 4.0, 0.0, 0.9, PursuitGains())
    right = tracker.command(se2.pose(5.0, -0.3, 0.0), 4.0, 0.0, 0.9, PursuitGains())
    on = tracker.command(se2.pose(5.0, 0.0, 0.0), 4.0, 0.0, 0.9, PursuitGains())
    assert left.steering < 0 < right.steering
    assert abs(on.steering) < 1e-6
    assert left.lateral_error == pytest.approx(0.3, abs=1e-3)


def test_controller_on_a_circle_steers_its_curvature() -> None:
    r = 8.0
    t = np.linspace(0, 2 * math.pi, int(2 * math.pi * r / 0.05), endpoint=False)
    path = np.column_stack((r * np.cos(t), r * np.sin(t)))
    kappa = np.full(len(path), 1 / r)
    line = Raceline(path, kappa, np.full(len(path), 5.0), 2 * math.pi * r / len(path), 0.9)
    gains = PursuitGains(understeer=0.0, delay=0.0)
    cmd = Tracker(line, CFG.car.wheelbase).command(
        se2.pose(r, 0.0, math.pi / 2), 5.0, 0.0, 0.9, gains
    )
    # Pure pursuit's chord to a point on the circle asks exactly the circle's steering.
    assert cmd.steering == pytest.approx(math.atan(CFG.car.wheelbase / r), rel=0.02)
    assert cmd.speed == pytest.approx(5.0)


def true_map(track_name: str = "seed") -> tuple[RaceMap, World]:
    """A race map made from the track's true walls, in the frame of the LiDAR at the start."""
    track = load_track(track_name)
    world = World(track, CFG, seed=0)
    origin = np.array(world.lidar_pose())
    inv = se2.inverse(origin)
    walls = np.vstack([geo.densify(track.left_wall, 0.02), geo.densify(track.right_wall, 0.02)])
    pts = se2.transform(inv, walls)
    occ = Occupancy.from_points(np.vstack([pts] * 3))  # three hits make a wall cell
    center = se2.transform(inv, track.centerline)
    corridor = Corridor(center, track.width_left, track.width_right)
    return RaceMap(occ, corridor, center, se2.pose(0.0, 0.0, 0.0), {"track": track.name}), world


def test_lost_confidence_falls_back_to_wf5_and_never_races_an_untrusted_pose() -> None:
    race_map, world = true_map()
    store = ParamStore()
    store.set("general.driver", "race")
    store.set("race.race_speed_scale", 0.7)  # the fallback is under test, not the limit
    driver = RaceDriver(CFG.car, race_map)
    stack = FastStack(world, CFG, store, driver=driver)
    session = stack.session(2, track_name="seed")
    seen: list[tuple[float, str, str, float]] = []
    kidnap_at: float | None = None
    while not session.done and world.time < 12.0:
        session.step()
        req = stack.core.request
        if req is None:
            continue
        race = req.debug.get("race", {})
        seen.append((world.time, race.get("phase", ""), req.limited_by, race.get("inliers", 0.0)))
        if kidnap_at is None and driver.phase is Phase.RACING and world.time > 6.0:
            s, _ = world.track.progress(world.state.x, world.state.y)
            p, t = world.track.point_at(s + 2.0)  # 2 m on along the track, same heading
            st = world.state
            world.vehicle.reset(float(p[0]), float(p[1]), math.atan2(t[1], t[0]))
            world.vehicle.state.vx = st.vx
            kidnap_at = world.time
    assert session.result().crashes == 0
    assert kidnap_at is not None, "the driver never raced on the true map"
    lost = [t for t, phase, _, _ in seen if phase == "lost" and t > kidnap_at]
    assert lost and lost[0] - kidnap_at <= 0.5
    # Every raceline request was made on a trusted pose.
    racing = [inl for _, _, why, inl in seen if why == "raceline"]
    assert racing and min(racing) >= store.current.race.min_inliers


def test_map_file_round_trip(tmp_path: Path) -> None:
    race_map, _ = true_map()
    path = save_map(race_map, tmp_path / "seed.npz")
    back = load_map(path)
    assert np.array_equal(back.occupancy.hits, race_map.occupancy.hits)
    assert np.allclose(back.wall_points(), race_map.wall_points())
    assert np.array_equal(back.corridor.center, race_map.corridor.center)
    assert np.array_equal(back.start, race_map.start)
    assert back.meta == race_map.meta


@pytest.mark.parametrize(
    ("damage", "key"),
    [
        ("garbage", ""),
        ("format", "format"),
        ("version", "version"),
        ("widths", "width_left"),
        ("missing", "center"),
    ],
)
def test_bad_map_files_are_refused_with_file_and_reason(
    tmp_path: Path, damage: str, key: str, capsys: pytest.CaptureFixture[str]
) -> None:
    import io

    race_map, _ = true_map()
    raw = encode(race_map)
    if damage == "garbage":
        raw = b"not a map"
    else:
        data = dict(np.load(io.BytesIO(raw), allow_pickle=False))
        if damage == "format":
            data["format"] = np.array("something-else")
        elif damage == "version":
            data["version"] = np.array(99)
        elif damage == "widths":
            data["width_left"] = -data["width_left"]
        else:
            del data["center"]
        buf = io.BytesIO()
        np.savez(buf, **data)
        raw = buf.getvalue()
    path = tmp_path / "bad.npz"
    path.write_bytes(raw)
    with pytest.raises(MapFileError) as exc:
        decode(raw, str(path))
    assert isinstance(exc.value, UsageError)
    assert exc.value.source == str(path) and exc.value.key == key and exc.value.reason
    assert main(["map", "show", str(path)]) == 2
    assert str(path) in capsys.readouterr().err
