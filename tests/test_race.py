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
from carctl.messages import MotorCommand, MotorDemand, SpeedLimit
from carctl.params import ParamStore
from carctl.pipeline import geometry as geo
from carctl.pipeline.race import se2
from carctl.pipeline.race.driver import Phase, RaceDriver
from carctl.pipeline.race.handling import Handling, Stability
from carctl.pipeline.race.posegraph import Edge, optimise
from carctl.pipeline.race.pursuit import PursuitGains, Tracker
from carctl.pipeline.race.raceline import Corridor, Raceline, plan_raceline, plan_speeds
from carctl.pipeline.race.racemap import RaceMap
from carctl.pipeline.race.scanmatch import CloudReference, align, scan_normals
from carctl.pipeline.speed_profile import CarLimits
from carctl.sim.track import load_track
from carctl.sim.world import World
from carctl.stack.fast import FastStack
from carctl.stack.mapping import track_map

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


def test_pose_graph_reaches_the_least_squares_optimum() -> None:
    from scipy.optimize import least_squares

    from carctl.pipeline.race.posegraph import cost

    # A noisy open lap of 80 nodes, closed by a looser loop edge.
    rng = np.random.default_rng(2)
    n = 80
    truth = np.array([[8.0 * math.sin(t), 5.0 * math.sin(2 * t), t] for t in np.linspace(0, 6, n)])
    edges = [
        Edge(k - 1, k, se2.between(truth[k - 1], truth[k]) + rng.normal(0, [0.02, 0.02, 0.004]))
        for k in range(1, n)
    ]
    edges.append(Edge(0, n - 1, se2.between(truth[0], truth[n - 1]), 0.05, 0.01))
    poses = [truth[0]]
    for e in edges[:-1]:
        poses.append(se2.compose(poses[-1], e.z))
    guess = np.array(poses)
    ours = optimise(guess, edges)

    def residuals(x: np.ndarray) -> np.ndarray:
        p = np.vstack((guess[:1], x.reshape(-1, 3)))
        return np.concatenate([_edge_residual(p, e) for e in edges])

    ref = least_squares(residuals, guess[1:].ravel(), xtol=1e-12, ftol=1e-12, gtol=1e-12)
    theirs = np.vstack((guess[:1], ref.x.reshape(-1, 3)))
    assert cost(ours, edges) <= cost(theirs, edges) * (1 + 1e-6)
    assert np.abs(ours[:, :2] - theirs[:, :2]).max() < 1e-5
    assert ours[0].tolist() == guess[0].tolist()


def _edge_residual(p: np.ndarray, e: Edge) -> np.ndarray:
    """One edge's weighted residual, written out plainly (the reference's)."""
    d = se2.between(p[e.i], p[e.j]) - e.z
    d[2] = se2.wrap(float(d[2]))
    return d / np.array([e.sigma_xy, e.sigma_xy, e.sigma_theta])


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


HANDLING = Handling.of(CFG.car, CFG.sim, 0.9)
LIMIT = HANDLING.grip_table(0.97, Stability(5.0, -2.0))


def test_controller_steers_back_onto_a_straight() -> None:
    gains = PursuitGains(delay=0.0)
    cmds = []
    for y in (0.3, -0.3, 0.0):
        tracker = Tracker(straight_line(), CFG.car.wheelbase)
        cmds.append(tracker.command(se2.pose(5.0, y, 0.0), 4.0, HANDLING, LIMIT, gains, 0.0))
    left, right, on = cmds
    assert left.steering < 0 < right.steering
    assert abs(on.steering) < 1e-6
    assert left.lateral_error == pytest.approx(0.3, abs=1e-3)


def test_controller_gives_the_planned_acceleration_through_the_actuation_delay() -> None:
    # A plan gaining speed down a straight as fast as the motor can (7 m/s² less drag and
    # rolling), as the race profile plans out of a bend. The simulator's car with its
    # actuation delay and speed loop: the request's grip bound is counted from the speed
    # the car has when the request acts, so the loop gives the drive and the car keeps up
    # with the plan; counted from the measured speed, it gave the room less 12/s × 0.05 s
    # × the acceleration, and the car fell behind by 0.3 m/s and more.
    from carctl.sim.vehicle import Vehicle

    sim, v0 = CFG.sim, 3.0
    line = straight_line(50.0)
    x = line.path[:, 0]
    v = np.full(len(x), v0)
    for i in range(1, len(x) // 2):
        a = sim.motor_accel_max - sim.rolling_resistance - sim.drag * v[i - 1] ** 2
        v[i] = math.sqrt(v[i - 1] ** 2 + 2.0 * a * line.ds)
    plan = Raceline(line.path, line.kappa, v, line.ds, 0.9)
    tracker = Tracker(plan, CFG.car.wheelbase)
    car = Vehicle(CFG.car, CFG.sim, 0.9)
    car.reset(1.0, 0.0, 0.0)
    car.state.vx = float(np.interp(1.0, x[: len(x) // 2], v[: len(x) // 2]))
    lags, t = [], 0.0
    while car.state.x < 6.0:  # 0.8 s: up to 8.5 m/s
        s = car.state
        cmd = tracker.command(
            se2.pose(s.x, s.y, s.yaw), s.speed, HANDLING, LIMIT, PursuitGains(), t
        )
        servo = CFG.car.steering_to_servo(cmd.steering)
        car.command(MotorCommand(servo=servo, erpm=CFG.car.speed_to_erpm(cmd.speed)))
        for _ in range(int(0.025 / 0.002)):
            car.step(0.002)
        t += 0.025
        lags.append(float(np.interp(car.state.x, x[: len(x) // 2], v[: len(x) // 2])) - s.speed)
    assert t > 0.7
    assert max(lags[8:]) < 0.15  # after the first 0.2 s (0.3 and growing before)
    assert lags[-1] < 0.1
    assert min(lags) > -0.1  # nor ahead of it


def circle_line(r: float, v: float) -> Raceline:
    t = np.linspace(0, 2 * math.pi, int(2 * math.pi * r / 0.05), endpoint=False)
    path = np.column_stack((r * np.cos(t), r * np.sin(t)))
    kappa = np.full(len(path), 1 / r)
    return Raceline(path, kappa, np.full(len(path), v), 2 * math.pi * r / len(path), 0.9)


def test_controller_on_a_circle_steers_the_tyres_steady_turn() -> None:
    r, v = 8.0, 7.0  # 6.1 m/s², 0.7 g: the tyres slip, the body points into the turn
    line = circle_line(r, v)
    steady = HANDLING.steady(v, 1 / r)
    # On the circle, its nose turned in by the steady body slip: on its course.
    pose = se2.pose(r, 0.0, math.pi / 2 - steady.body_slip)
    tracker = Tracker(line, CFG.car.wheelbase)
    tracker.yaw.r = v / r  # turning as steadily as the circle (no yaw to damp)
    cmd = tracker.command(pose, v, HANDLING, LIMIT, PursuitGains(delay=0.0), 0.0)
    # The steering of the steady turn (well above the kinematic atan(L / r)) ...
    assert cmd.steering == pytest.approx(steady.steering, abs=0.004)
    assert cmd.steering > math.atan(CFG.car.wheelbase / r) + 0.01
    # ... and the slip the course was taken with is the steady one (nose in: < 0).
    assert cmd.body_slip == pytest.approx(steady.body_slip, abs=1e-6) and cmd.body_slip < -0.05


def test_steady_turns_match_circles_driven_in_the_simulator() -> None:
    # Identify the tyres as on the car: hold a steering angle and a speed, read the yaw
    # rate and the body slip once the turn has settled; the model must agree.
    from carctl.sim.vehicle import Vehicle

    for steer_deg, speed in ((3.0, 6.0), (4.5, 7.0), (8.0, 4.5)):
        car = Vehicle(CFG.car, CFG.sim, 0.9)
        car.reset(0.0, 0.0, 0.0)
        car.state.vx = speed
        car.set_drive(MotorDemand("rpm", CFG.car.speed_to_erpm(speed)))
        car.set_servo(CFG.car.steering_to_servo(math.radians(steer_deg)))
        for _ in range(2000):  # 4 s
            car.step(0.002)
        s = car.state
        kappa = s.yaw_rate / s.speed
        model = HANDLING.steady(s.speed, kappa)
        assert math.degrees(model.steering) == pytest.approx(steer_deg, abs=0.4)
        assert math.degrees(model.body_slip) == pytest.approx(
            math.degrees(math.atan2(s.vy, s.vx)), abs=0.15
        )


def test_controller_laps_a_circle_at_the_friction_limit() -> None:
    # The car's own model (the simulator's), true pose, the actuation delay and servo slew:
    # the tracker must hold a circle at 95 % of the speed its tyres can hold there (0.86
    # of the friction circle sideways, the drive against drag besides), for two laps.
    from carctl.sim.vehicle import Vehicle

    r = 6.0
    grip = HANDLING.grip_table(0.95, Stability(4.0, -4.0))
    v = 0.95 * float(np.sqrt(grip.lateral_max(np.array(6.0)) * r))
    line = circle_line(r, v)
    tracker = Tracker(line, CFG.car.wheelbase)
    car = Vehicle(CFG.car, CFG.sim, 0.9)
    steady = HANDLING.steady(v, 1 / r)  # already in the turn, as it settles
    car.reset(r, 0.0, math.pi / 2 - steady.body_slip)
    car.state.vx = v * math.cos(steady.body_slip)
    car.state.vy = v * math.sin(steady.body_slip)
    car.state.yaw_rate = tracker.yaw.r = v / r
    car.state.steering = steady.steering
    errors, t, cmd_speed = [], 0.0, v
    for _ in range(int(2 * 2 * math.pi * r / v / 0.025)):
        s = car.state
        cmd = tracker.command(
            se2.pose(s.x, s.y, s.yaw), s.speed, HANDLING, LIMIT, PursuitGains(), t
        )
        cmd_speed = cmd.speed
        car.command(
            MotorCommand(
                servo=CFG.car.steering_to_servo(cmd.steering),
                erpm=CFG.car.speed_to_erpm(cmd_speed),
            )
        )
        for _ in range(int(0.025 / 0.002)):
            car.step(0.002)
        t += 0.025
        errors.append(abs(math.hypot(car.state.x, car.state.y) - r))
        assert not car.state.sliding
    assert max(errors[40:]) < 0.05  # after the first second
    assert car.state.speed == pytest.approx(v, rel=0.05)


def true_map(track_name: str = "seed") -> tuple[RaceMap, World]:
    """A race map made from the track's true walls, in the frame of the LiDAR at the start."""
    track = load_track(track_name)
    world = World(track, CFG, seed=0)
    return track_map(track, np.array(world.lidar_pose())), world


def test_wf5_crawls_only_while_mapping_and_drives_on_once_the_loop_is_closed() -> None:
    # The mapping lap's scans are taken under mapping_speed; once the loop is closed, the
    # map and the raceline are computed (2 s of the fast simulator's clock) and the pose
    # confirmed in the new map while WF5 drives under planning_speed, down the straight.
    world = World(load_track("seed"), CFG, seed=0)
    store = ParamStore()
    store.set("general.driver", "race")
    driver = RaceDriver(CFG.car, sim=CFG.sim, safety=CFG.safety)
    stack = FastStack(world, CFG, store, driver=driver)
    session = stack.session(2, track_name="seed")
    speeds: dict[str, list[float]] = {"mapping": [], "planning": []}
    inner = driver.step

    def step(scan, params, state):  # type: ignore[no-untyped-def]
        out = inner(scan, params, state)
        speeds.setdefault(out.debug["race"]["phase"], []).append(out.speed)
        return out

    driver.step = step  # type: ignore[method-assign]
    while not session.done and driver.phase is not Phase.RACING:
        session.step()
    rp = store.current.race
    assert driver.phase is Phase.RACING and world.crash is None
    assert max(speeds["mapping"]) <= rp.mapping_speed + 1e-9
    assert max(speeds["planning"]) <= rp.planning_speed + 1e-9
    assert max(speeds["planning"]) > rp.mapping_speed + 1.0
    # The handed-over pose is confirmed (LOST for a few scans) at the same cap, not at the
    # fallback's (a car that lost its pose while racing).
    assert max(speeds["lost"]) <= rp.planning_speed + 1e-9
    assert max(speeds["lost"]) > rp.fallback_speed + 0.5


def test_lost_confidence_falls_back_to_wf5_and_never_races_an_untrusted_pose() -> None:
    race_map, world = true_map()
    store = ParamStore()
    store.set("general.driver", "race")
    driver = RaceDriver(CFG.car, race_map)
    stack = FastStack(world, CFG, store, driver=driver)
    session = stack.session(2, track_name="seed")
    seen: list[tuple[float, str, str, float]] = []
    pose_errors: list[tuple[float, float]] = []  # time, m between the raced pose and the car
    origin = np.array(world.lidar_pose())
    kidnap_at: float | None = None
    while not session.done and (kidnap_at is None or world.time < kidnap_at + 3.0):
        session.step()
        req = stack.core.request
        if req is None:
            continue
        race = req.debug.get("race", {})
        seen.append((world.time, race.get("phase", ""), req.limited_by, race.get("inliers", 0.0)))
        if req.limited_by == SpeedLimit.RACELINE:
            est = se2.transform(origin, np.array([race["pose"][:2]]))[0]
            pose_errors.append(
                (world.time, math.hypot(est[0] - world.state.x, est[1] - world.state.y))
            )
        # On the start straight in the second lap, at speed: 2 m along a featureless
        # straight, where the scan alone looks the same.
        on_straight = -5.0 < world.state.x < -2.0 and world.state.y < 0.5
        if kidnap_at is None and driver.phase is Phase.RACING and world.timer.laps and on_straight:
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
    racing = [inl for _, _, why, inl in seen if why == SpeedLimit.RACELINE]
    assert racing and min(racing) >= store.current.race.min_inliers
    # Before the kidnap and once it was found, the raceline was driven on the car's pose
    # (to within the distance the car covers between a scan and the next control tick).
    found = lost[0]
    assert max(e for t, e in pose_errors if t < kidnap_at or t > found) < 0.3
    assert any(t > found for t, _ in pose_errors)  # and it raced again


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
        ("twice", "cells"),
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
        elif damage == "twice":
            data["cells"][1] = data["cells"][0]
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


def test_box_least_squares_agrees_with_lsq_linear() -> None:
    from scipy import sparse
    from scipy.optimize import lsq_linear

    from carctl.pipeline.race.raceline import box_least_squares

    rng = np.random.default_rng(3)
    n = 60
    a = sparse.diags(
        [rng.normal(size=n - 1), 2.0 + rng.random(n), rng.normal(size=n - 1)], [-1, 0, 1]
    )
    b = rng.normal(size=n) * 3.0
    lo, hi = -np.full(n, 0.5), np.full(n, 0.3)
    ours = box_least_squares(sparse.csc_matrix(a), b, lo, hi)
    ref = lsq_linear(a.toarray(), b, bounds=(lo, hi), method="bvls").x
    assert np.allclose(ours, ref, atol=1e-7)
    assert ((ours >= lo - 1e-12) & (ours <= hi + 1e-12)).all()
    assert 0 < int(((ours <= lo + 1e-9) | (ours >= hi - 1e-9)).sum()) < n  # bounds bind


def test_race_profile_holds_its_turns_and_brakes_in_a_straight_line() -> None:
    from carctl.pipeline.speed_profile import friction_profile, grip_profile

    corridor = oval(20.0, 5.0, 1.0)
    limits = CarLimits.of(CFG.car, CFG.sim)
    line = plan_raceline(corridor, 0.25, 0.9, limits)
    grip = HANDLING.grip_table(0.95, Stability(4.0, -4.0), 0.85)
    plain = friction_profile(line.kappa, line.ds, 0.9, limits)
    race = grip_profile(line.kappa, line.ds, limits, grip)
    assert (race <= plain + 1e-9).all() and race.mean() < plain.mean()
    # Every turn is one the tyres hold at that speed, with the drive against the drag.
    a_lat = race**2 * np.abs(line.kappa)
    for v, y in zip(race[::40], a_lat[::40], strict=True):
        hold = HANDLING.tyre_accel(0.0, float(v)) + HANDLING.cornering_drag(float(y))
        assert max(HANDLING.usage(float(y), hold)) <= 0.95 + 1e-3
    # Braking into a bend unloads the rear: at speed the car turns oversteer.
    assert HANDLING.yaw_growth(8.5, 5.0, -5.0) > HANDLING.yaw_growth(8.5, 5.0, 0.0) + 3.0
    assert grip.room(6.0, 8.5)[1] < grip.room(0.0, 8.5)[1] - 2.0


def test_plan_slows_where_the_emergency_stop_would_fire() -> None:
    from carctl.config import SafetyConfig
    from carctl.pipeline.race.clearance import request_caps, turn_in
    from carctl.pipeline.sweep import STRAIGHT, Sweep, stopping_distance

    # A straight that ends in a wall 20 m on: 10 m/s all the way would hit it.
    x = np.arange(0.0, 20.0, 0.05)
    path = np.column_stack((x, np.zeros_like(x)))
    line = Raceline(path, np.zeros(len(x)), np.full(len(x), 10.0), 0.05, 0.9)
    wall = np.column_stack((np.full(41, 21.0), np.linspace(-1.0, 1.0, 41)))
    safety = SafetyConfig()
    sweep = Sweep(CFG.car, CFG.lidar.mount_x, safety.estop_side_margin)
    caps = request_caps(line, line.v, wall, HANDLING, sweep, safety.estop_margin)
    i = int(np.argmin(np.abs(x - 15.0)))
    free = 21.0 - 15.0 - CFG.car.length / 2.0
    assert caps[i] < 10.0
    assert stopping_distance(caps[i], 0.9, safety.estop_margin) == pytest.approx(free, abs=0.1)
    assert not np.isfinite(caps[: int(np.argmin(np.abs(x - 5.0)))]).any()  # far away: free
    # Turning in: a dip under the stop's straight on becomes a hair into the bend.
    assert turn_in(0.005, 0.1) == pytest.approx(1.1 * STRAIGHT)
    assert turn_in(0.005, -0.1) == pytest.approx(-1.1 * STRAIGHT)
    assert turn_in(0.005, 0.0) == 0.005 and turn_in(0.05, 0.1) == 0.05


def test_yaw_observer_follows_the_car_through_a_steering_step() -> None:
    from carctl.pipeline.race.yaw import YawObserver
    from carctl.sim.vehicle import Vehicle

    speed = 7.0
    car = Vehicle(CFG.car, CFG.sim, 0.9)
    car.reset(0.0, 0.0, 0.0)
    car.state.vx = speed
    car.set_drive(MotorDemand("rpm", CFG.car.speed_to_erpm(speed)))
    observer = YawObserver()
    observer.advance(0.0, speed, HANDLING, 0.0)
    steer = math.radians(4.5)
    car.set_servo(CFG.car.steering_to_servo(steer))  # acts after the actuation delay
    observer.command(0.0, steer)
    peak_car = peak_model = 0.0
    for k in range(1, 41):  # 1 s of scans, no correction from headings
        for _ in range(int(0.025 / 0.002)):
            car.step(0.002)
        observer.advance(0.025 * k, car.state.speed, HANDLING, 0.0)
        peak_car, peak_model = max(peak_car, car.state.yaw_rate), max(peak_model, observer.r)
        assert observer.r == pytest.approx(car.state.yaw_rate, abs=0.15)
    # The overshoot the damping is there for: the peak well above the settled rate.
    assert peak_model == pytest.approx(peak_car, rel=0.1)
    assert peak_car > 1.2 * car.state.yaw_rate


def test_the_wall_field_pairs_each_cell_with_its_nearest_wall_cell_within_reach() -> None:
    from scipy.spatial import cKDTree

    from carctl.pipeline.race.gridmap import FIELD_REACH, TILE_ROWS, field_from_points

    rng = np.random.default_rng(5)
    # Wall points on a few segments over an area taller than a tile of the transform.
    ends = rng.uniform([0.0, 0.0], [25.0, 40.0], size=(8, 2, 2))
    t = np.linspace(0.0, 1.0, 400)[:, None]
    pts = np.vstack([a + t * (b - a) for a, b in ends])
    field = field_from_points(pts)
    spec = field.spec
    assert spec.height > 2 * TILE_ROWS
    col, row, _ = spec.cells(pts)
    wall_cells = cKDTree(np.column_stack((row, col)).astype(float))
    cells = rng.integers([0, 0], [spec.height, spec.width], size=(4000, 2))
    d, _ = wall_cells.query(cells.astype(float))
    d *= spec.resolution
    near = field.nearest[cells[:, 0], cells[:, 1]]
    within = d <= FIELD_REACH
    assert within.sum() > 200 and (~within).sum() > 200
    assert (near[~within] == -1).all()
    assert np.allclose(field.distance[cells[within, 0], cells[within, 1]], d[within], atol=1e-5)
    owner = np.column_stack((row, col))[near[within]]
    assert np.allclose(np.hypot(*(owner - cells[within]).T) * spec.resolution, d[within])


def test_a_pose_lagging_along_a_straight_is_corrected_in_place_without_falling_back() -> None:
    race_map, world = true_map()
    store = ParamStore()
    store.set("general.driver", "race")
    driver = RaceDriver(CFG.car, race_map)
    stack = FastStack(world, CFG, store, driver=driver)
    session = stack.session(2, track_name="seed")
    origin = np.array(world.lidar_pose())
    moved_at: float | None = None
    phases: list[tuple[float, str]] = []
    errors: list[tuple[float, float]] = []
    while not session.done and (moved_at is None or world.time < moved_at + 1.5):
        session.step()
        req = stack.core.request
        if req is None:
            continue
        race = req.debug.get("race", {})
        phases.append((world.time, race.get("phase", "")))
        if "pose" in race:
            est = se2.transform(origin, np.array([race["pose"][:2]]))[0]
            errors.append((world.time, math.hypot(est[0] - world.state.x, est[1] - world.state.y)))
        # The car 0.7 m on along the start straight in the second lap: what the tracking's
        # lag along a straight the map has a little too long looks like.
        on_straight = -5.0 < world.state.x < -2.0 and world.state.y < 0.5
        if moved_at is None and driver.phase is Phase.RACING and world.timer.laps and on_straight:
            s, _ = world.track.progress(world.state.x, world.state.y)
            p, t = world.track.point_at(s + 0.7)
            vx = world.state.vx
            world.vehicle.reset(float(p[0]), float(p[1]), math.atan2(t[1], t[0]))
            world.vehicle.state.vx = vx
            moved_at = world.time
    assert session.result().crashes == 0
    assert moved_at is not None, "the driver never raced on the true map"
    assert driver.corrections >= 1
    assert all(phase == "racing" for t, phase in phases if t >= moved_at)
    assert max(e for t, e in errors if t > moved_at + 0.5) < 0.2
