"""Backing off a block: the swept path, when the car backs off, and a stuck hairpin exit."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from carctl.config import Config
from carctl.messages import DriveRequest, Scan
from carctl.params import ParamStore
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.recovery import (
    ARMED_S,
    BACK_S,
    BACK_SPEED,
    MAX_ATTEMPTS,
    MAX_DT,
    MIN_BACK,
    PROGRESS_M,
    REACH,
    WAIT_S,
    Footprint,
    Recovery,
    path_clear,
)
from carctl.pipeline.step import StepOutcome
from carctl.runtime.core import OnStep
from carctl.sim.obstacles import Box, parse_obstacles
from carctl.sim.runner import RunResult
from carctl.sim.track import load_track
from carctl.sim.world import World
from carctl.stack.fast import FastStack

CFG = Config()
CAR = CFG.car
BODY = Footprint.of(CAR)
LOCK = CAR.max_steering_angle
NONE = np.zeros(0)


def pts(*xy: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    a = np.array(xy, dtype=float).reshape(-1, 2)
    return a[:, 0], a[:, 1]


def test_the_footprint_lies_behind_the_lidar() -> None:
    assert BODY.rear == -CAR.length and BODY.front == 0.0
    assert BODY.half_width == CAR.width / 2.0 and BODY.axle == -CAR.wheelbase


def test_path_clear_straight_back() -> None:
    assert path_clear(NONE, NONE, 0.0, 0.5, BODY, CAR.wheelbase)
    # A post 0.3 m behind the body: within 0.5 m of backing, not within 0.2 m.
    x, y = pts((BODY.rear - 0.3, 0.0))
    assert not path_clear(x, y, 0.0, 0.5, BODY, CAR.wheelbase)
    assert path_clear(x, y, 0.0, 0.2, BODY, CAR.wheelbase)
    # What stands ahead of the car or well beside it is not on the way back.
    x, y = pts((0.2, 0.0), (-0.3, 0.5), (-0.3, -0.5))
    assert path_clear(x, y, 0.0, 0.5, BODY, CAR.wheelbase)


def test_backing_at_full_lock_sweeps_the_far_side_wide() -> None:
    # Backing at full lock the car turns about a centre on the side its wheels point to
    # (0.56 m from the rear axle), and the body's other side sweeps a wide arc: a post right
    # of the rear half of the body is hit backing with the wheels left, not straight back
    # or with the wheels right.
    x, y = pts((BODY.rear + 0.05, -BODY.half_width - 0.1))
    assert path_clear(x, y, 0.0, 0.5, BODY, CAR.wheelbase)
    assert path_clear(x, y, -LOCK, 0.5, BODY, CAR.wheelbase)
    assert not path_clear(x, y, LOCK, 0.5, BODY, CAR.wheelbase)
    assert not path_clear(x, -y, -LOCK, 0.5, BODY, CAR.wheelbase)  # mirrored


def stop(limited_by: str = "obstacle") -> DriveRequest:
    return DriveRequest(0.0, 0.1, 0.0, 0.0, limited_by, {"target": [0.3, 0.4]})


def go(speed: float = 1.0) -> DriveRequest:
    return DriveRequest(speed, 0.0, 0.0, speed, "max_speed", {"target": [1.0, 0.0]})


def drive(
    rec: Recovery,
    t0: float,
    t1: float,
    wanted: DriveRequest | None = None,
    speed: float = 0.0,
    target_y: float = 0.4,
) -> list[DriveRequest | None]:
    """Scans every 25 ms from t0 to t1, the car at ``speed`` (standing before a block
    unless told otherwise)."""
    want = wanted or stop()
    times = np.arange(t0, t1, 0.025)
    return [rec.step(float(t), speed, want, target_y, NONE, NONE) for t in times]


def arrive(rec: Recovery, t: float, metres: float = 0.6, target_y: float = 0.4) -> None:
    """The car starts, drives ``metres`` at 1 m/s and is braking to a stand at ``t``."""
    rec.step(t - metres - 0.025, 0.0, go(), target_y, NONE, NONE)
    drive(rec, t - metres, t - 0.01, wanted=go(), speed=1.0, target_y=target_y)
    rec.step(t, 0.15, stop(), target_y, NONE, NONE)


def start_back_off(rec: Recovery, t: float) -> float:
    """Stand from ``t`` until the car backs off; the time of the first backing request."""
    while rec.step(t, 0.0, stop(), 0.4, NONE, NONE) is None:
        t += 0.025
        assert t < 100.0, "never backed off"
    return t


def back_off(rec: Recovery, t: float) -> tuple[list[DriveRequest], float]:
    """Stand from ``t`` until the car backs off, then back at ``BACK_SPEED`` until the
    recovery hands the car back; the backing requests and the time it ended."""
    t = start_back_off(rec, t)
    backing: list[DriveRequest] = []
    while (r := rec.step(t, -BACK_SPEED, stop(), 0.4, NONE, NONE)) is not None:
        backing.append(r)
        t += 0.025
    return backing, t


def test_backs_off_after_standing_before_the_block() -> None:
    rec = Recovery(CAR)
    arrive(rec, 0.0)
    assert rec.step(0.0, 1.0, stop(), 0.4, NONE, NONE) is None  # still rolling
    waiting = drive(rec, 0.1, 0.1 + WAIT_S - 0.03)
    assert all(r is None for r in waiting)
    backing = drive(rec, 0.1 + WAIT_S, 0.1 + WAIT_S + BACK_S - 0.03)
    assert all(r is not None for r in backing)
    first = backing[0]
    assert first is not None and first.speed == -BACK_SPEED and first.limited_by == "recovery"
    assert first.steering == -LOCK  # target on the left: wheels right, nose swings left
    assert first.debug["recovery"]["steering"] == -LOCK
    assert first.debug["target"] == [0.3, 0.4]  # the HUD still sees what the driver saw
    assert first.debug["recovery"]["attempts"] == 1
    # After BACK_S the driver drives again; driving on and standing again, it backs off
    # again.
    after = rec.step(0.1 + WAIT_S + BACK_S + 0.01, -0.4, stop(), 0.4, NONE, NONE)
    assert after is None
    t = 0.1 + WAIT_S + BACK_S + 0.7
    arrive(rec, t)
    again = drive(rec, t + 0.025, t + WAIT_S + 0.1)
    assert again[-1] is not None and again[-1].debug["recovery"]["attempts"] == 2


def test_the_car_backs_only_over_ground_it_has_just_driven_across() -> None:
    rec = Recovery(CAR)
    arrive(rec, 0.0, metres=2.0)
    backing, t = back_off(rec, 0.025)
    # The credit is the half metre of ground driven last; backing at BACK_SPEED spends it.
    assert backing[0].debug["recovery"]["until"] == pytest.approx(
        backing[0].stamp + REACH / BACK_SPEED
    )
    assert len(backing) * 0.025 * BACK_SPEED == pytest.approx(REACH, abs=0.03)
    # Standing again at once, with no ground crossed since: no second back-off.
    assert all(r is None for r in drive(rec, t, t + 2.0))
    # Driving on 0.3 m earns 0.3 m: the next back-off lasts 0.6 s, not BACK_S.
    t += 3.0
    arrive(rec, t, metres=0.3)
    backing, t = back_off(rec, t + 0.025)
    assert len(backing) * 0.025 * BACK_SPEED == pytest.approx(0.3, abs=0.03)
    # Less than MIN_BACK of ground: not worth a back-off.
    t += 3.0
    arrive(rec, t, metres=MIN_BACK / 2.0)
    assert all(r is None for r in drive(rec, t + 0.025, t + 2.0))


def test_a_backing_faster_than_planned_ends_when_the_ground_is_used_up() -> None:
    rec = Recovery(CAR)
    arrive(rec, 0.0)
    t = start_back_off(rec, 0.025)
    steps = 0
    while rec.step(t, -1.0, stop(), 0.4, NONE, NONE) is not None:  # twice BACK_SPEED
        steps += 1
        t += 0.025
    assert steps * 0.025 * 1.0 == pytest.approx(REACH, abs=0.03)  # 0.5 s, not BACK_S


def test_a_stalled_scan_stream_earns_no_credit_for_its_gap() -> None:
    rec = Recovery(CAR)
    rec.step(0.0, 1.0, go(), 0.4, NONE, NONE)
    rec.step(5.0, 1.0, go(), 0.4, NONE, NONE)  # 5 s without a scan: counted as MAX_DT
    rec.step(5.0 + MAX_DT / 2.0, 0.0, stop(), 0.4, NONE, NONE)
    backing, _ = back_off(rec, 5.0 + MAX_DT)
    assert len(backing) * 0.025 * BACK_SPEED <= MAX_DT * 1.0 + 0.02


def test_after_three_tries_without_getting_on_the_car_stands_stuck() -> None:
    rec = Recovery(CAR)
    t = 0.0
    for attempt in range(1, MAX_ATTEMPTS + 1):
        arrive(rec, t)
        backing, t = back_off(rec, t + 0.025)
        assert backing[0].debug["recovery"]["attempts"] == attempt
        t += 0.7  # drives the 0.6 m back to the block: not PROGRESS_M
    arrive(rec, t)
    out = drive(rec, t + 0.025, t + ARMED_S + 2.0)  # standing longer than ARMED_S too
    assert all(r is not None for r in out)
    for r in out:
        assert r is not None and r.limited_by == "stuck" and r.speed == 0.0
        assert r.debug["recovery"]["stuck"] is True and r.debug["target"] == [0.3, 0.4]
    # A gap that reads open on one scan does not start the car toward the block...
    t += ARMED_S + 2.0
    flicker = rec.step(t, 0.0, go(), 0.4, NONE, NONE)
    assert flicker is not None and flicker.limited_by == "stuck" and flicker.speed == 0.0
    assert drive(rec, t + 0.025, t + 0.1)[-1] is not None  # closed again: still stuck
    # ... a way open for WAIT_S does: the car drives on, and once it has got PROGRESS_M on,
    # a new block gets its tries again.
    t += 0.125
    held = drive(rec, t, t + WAIT_S - 0.03, wanted=go())
    assert all(r is not None and r.limited_by == "stuck" for r in held)
    t += WAIT_S
    assert rec.step(t, 0.0, go(), 0.4, NONE, NONE) is None
    arrive(rec, t + PROGRESS_M + 0.2, metres=PROGRESS_M + 0.1)
    backing, _ = back_off(rec, t + PROGRESS_M + 0.225)
    assert backing and backing[0].debug["recovery"]["attempts"] == 1


def test_a_stuck_car_that_moved_waits_afresh_when_it_stands_again() -> None:
    rec = Recovery(CAR)
    t = 0.0
    for _ in range(MAX_ATTEMPTS):
        arrive(rec, t)
        _, t = back_off(rec, t + 0.025)
        t += 0.7
    arrive(rec, t)
    assert drive(rec, t + 0.025, t + 1.0)[-1] is not None  # stuck
    t += 1.0
    assert drive(rec, t, t + WAIT_S + 0.05, wanted=go())[-1] is None  # open: let go
    t += WAIT_S + 0.05
    rec.step(t, 0.5, go(), 0.4, NONE, NONE)  # it rolls a little, then stands again
    again = drive(rec, t + 0.025, t + 0.2, wanted=go())
    assert all(r is not None and r.limited_by == "stuck" for r in again)


def test_reset_forgets_the_credit_and_the_tries() -> None:
    rec = Recovery(CAR)
    arrive(rec, 0.0)
    rec.reset()
    assert rec.attempts == 0
    assert all(r is None for r in drive(rec, 0.025, 2.0))  # nothing driven since the reset


def test_the_nose_turns_to_a_target_on_the_right() -> None:
    rec = Recovery(CAR)
    arrive(rec, 0.0, target_y=-0.4)
    out = [rec.step(t, 0.0, stop(), -0.4, NONE, NONE) for t in np.arange(0.1, 1.0, 0.025)]
    backing = [r for r in out if r is not None]
    assert backing and backing[0].steering == LOCK


@pytest.mark.parametrize("cause", ["min_speed", "no walls", "max_speed", "corner"])
def test_only_a_block_ahead_backs_the_car_off(cause: str) -> None:
    rec = Recovery(CAR)
    arrive(rec, 0.0)
    assert all(r is None for r in drive(rec, 0.1, 3.0, wanted=stop(cause)))


def test_a_car_put_down_before_a_box_does_not_back_off() -> None:
    rec = Recovery(CAR)  # never moved: the stop is not one it braked for
    assert all(r is None for r in drive(rec, 0.0, 3.0))
    rec = Recovery(CAR)
    arrive(rec, 0.0)
    assert all(r is None for r in drive(rec, 3.1, 6.0))  # moved too long ago


def test_a_blocked_path_back_is_not_taken() -> None:
    wall = pts(*[(BODY.rear - 0.2, y) for y in np.arange(-1.0, 1.01, 0.04)])
    rec = Recovery(CAR)
    arrive(rec, 0.0)
    out = [rec.step(t, 0.0, stop(), 0.4, *wall) for t in np.arange(0.1, 2.0, 0.025)]
    assert all(r is None for r in out)
    # A post left of the body, which backing with the wheels right sweeps: straight back.
    post = pts((BODY.rear + 0.05, BODY.half_width + 0.1))
    rec = Recovery(CAR)
    arrive(rec, 0.0)
    out = [rec.step(t, 0.0, stop(), 0.4, *post) for t in np.arange(0.1, 1.0, 0.025)]
    backing = [r for r in out if r is not None]
    assert backing and backing[0].steering == 0.0


def test_backing_stops_when_something_comes_into_the_way() -> None:
    rec = Recovery(CAR)
    arrive(rec, 0.0)
    t = start_back_off(rec, 0.1)
    behind = pts(*[(BODY.rear - 0.15, y) for y in np.arange(-1.0, 1.01, 0.04)])
    assert rec.step(t + 0.025, -0.3, stop(), 0.4, *behind) is None
    # ... and it does not resume when the way clears: it stands, then decides anew.
    assert rec.step(t + 0.05, -0.1, stop(), 0.4, NONE, NONE) is None


def _drive(
    world: World, seconds: float, recovery: bool = True
) -> tuple[list[DriveRequest], list[tuple[float, float]], RunResult]:
    """WF5 with obstacle avoidance driving ``world`` for up to ``seconds``: its requests,
    the car's position on each scan, and the run's result."""
    store = ParamStore()
    store.set("wall_following.use_obstacle_avoidance", True)
    store.set("wall_following.obstacle_recovery", recovery)
    stack = FastStack(world, world.config, store)
    requests: list[DriveRequest] = []
    positions: list[tuple[float, float]] = []

    def record(step: int, scan: Scan, est: VehicleEstimate, outcome: StepOutcome) -> None:
        assert outcome.request is not None
        requests.append(outcome.request)
        positions.append((world.state.x, world.state.y))

    stack.core.observers.append(OnStep(record))
    result = stack.run(1, track_name=world.track.name, max_sim_time=seconds)
    return requests, positions, result


def _hairpin_exit(
    recovery: bool, run_up: float = 0.4
) -> tuple[World, list[DriveRequest], RunResult]:
    """The seed track's second hairpin with placement 8's box at its exit, the car rolling
    at 1 m/s toward the box with its nose to the outer wall, ``run_up`` m behind the spot
    0.4 m behind the box where closed-loop laps stopped for good. (0.6 m until the
    simulator's actuation delay became exact, 2 ms longer: from 0.6 m the car now gets
    round the box without stopping, recovery or not.)"""
    track = load_track("seed")
    world = World(track, CFG, obstacles=parse_obstacles("auto:4:8", track), seed=0)
    yaw = -1.12
    world.vehicle.reset(-1.85 - run_up * math.cos(yaw), 11.93 - run_up * math.sin(yaw), yaw)
    world.vehicle.state.vx = 1.0
    requests, _, result = _drive(world, 8.0, recovery)
    return world, requests, result


def test_the_car_backs_out_of_a_hairpin_exit_it_cannot_pass() -> None:
    world, requests, result = _hairpin_exit(recovery=True)
    assert result.crashes == 0
    assert any(r.limited_by == "recovery" for r in requests)
    s, _ = world.track.progress(world.state.x, world.state.y)
    assert s > 42.0  # past the box (s = 39.5 m)
    world, requests, result = _hairpin_exit(recovery=False)
    assert not any(r.limited_by == "recovery" for r in requests)
    s, _ = world.track.progress(world.state.x, world.state.y)
    assert s < 39.5 and math.hypot(world.state.vx, world.state.vy) < 0.05  # stands there


def test_a_car_put_down_rolling_before_the_box_does_not_back_over_ground_it_never_saw() -> None:
    world, requests, _ = _hairpin_exit(recovery=True, run_up=0.0)
    assert not any(r.limited_by == "recovery" for r in requests)  # it rolled ~0.1 m only
    s, _ = world.track.progress(world.state.x, world.state.y)
    assert s < 39.5 and math.hypot(world.state.vx, world.state.vy) < 0.05


def test_a_track_blocked_from_wall_to_wall_gets_three_tries_then_the_car_stands() -> None:
    track = load_track("seed")
    p, t = track.point_at(6.0)  # a box 3 m wide across the first straight
    block = Box(float(p[0]), float(p[1]), 0.3, 3.0, math.atan2(float(t[1]), float(t[0])))
    world = World(track, CFG, obstacles=[block], seed=0)
    requests, positions, result = _drive(world, 30.0)
    assert result.crashes == 0
    causes = [r.limited_by.split("+")[0] for r in requests]
    backs = [c for c, _ in itertools.groupby(causes) if c == "recovery"]
    assert len(backs) == MAX_ATTEMPTS
    assert causes[-1] == "stuck" and requests[-1].speed == 0.0
    # Never more than the credit behind the farthest point reached along the track.
    s = np.unwrap(np.array([track.progress(*q)[0] for q in positions]) / track.length * 2 * np.pi)
    s *= track.length / (2 * np.pi)
    assert float((np.maximum.accumulate(s) - s).max()) <= REACH + 0.1
    # Standing stuck, it does not lurch toward the box each time a gap flickers open for a
    # scan (it did every second or so): only a way open for WAIT_S lets it go.
    first = causes.index("stuck")
    starts = sum(
        1
        for a, b in itertools.pairwise(requests[first:])
        if a.limited_by == "stuck" and b.limited_by != "stuck" and b.speed > 0.0
    )
    assert starts <= 2
    tail = np.array(positions[-400:])
    assert float(np.hypot(*(tail - tail[-1]).T).max()) < 0.02  # the last 10 s: < 2 cm
