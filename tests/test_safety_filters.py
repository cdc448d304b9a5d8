"""Each safety filter alone, on the stepped clock (no asyncio, no devices)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from carctl.clock import SteppedClock
from carctl.config import Config, SafetyConfig
from carctl.hw.gamepad import GamepadState
from carctl.messages import Scan
from carctl.pipeline.physics import steering_limit
from carctl.safety import BatteryGuard, EmergencyStop, FaultLatch, HeartbeatSource
from carctl.safety.battery import detect_cells
from carctl.safety.deadman import Deadman, read_deadman
from carctl.safety.estop import stopping_distance
from carctl.safety.teleop import manual_request

CFG = Config()
SAFE = CFG.safety


def pad(
    *buttons: str,
    connected: bool = True,
    left_x: float = 0.0,
    left_trigger: float = 0.0,
    right_trigger: float = 0.0,
) -> GamepadState:
    return GamepadState(
        connected,
        0.0,
        left_x=left_x,
        left_trigger=left_trigger,
        right_trigger=right_trigger,
        buttons=frozenset(buttons),
    )


def test_heartbeat_expires_and_serves_one_client_at_a_time() -> None:
    clock = SteppedClock()
    hb = HeartbeatSource(expiry=0.2)
    assert not hb.held(clock.now())
    assert hb.beat("phone", clock.now())
    clock.advance(0.15)
    assert hb.held(clock.now())
    assert not hb.beat("laptop", clock.now())  # the phone controls
    clock.advance(0.06)
    assert not hb.held(clock.now())  # 210 ms since the last beat
    assert hb.beat("laptop", clock.now())  # an expired owner hands over
    hb.release("phone")  # not the owner: ignored
    assert hb.held(clock.now())
    hb.release("laptop")
    assert not hb.held(clock.now())


def test_deadman_roles_manual_wins_and_the_gamepad_wins_over_the_hud() -> None:
    hb = HeartbeatSource()
    hb.beat("hud", 0.0)
    none = Deadman()
    assert read_deadman(pad("lb"), none, hb, SAFE, 0.0) == Deadman(True, False, "gamepad")
    assert read_deadman(pad("rb"), none, hb, SAFE, 0.0) == Deadman(False, True, "gamepad")
    assert read_deadman(pad("lb", "rb"), none, hb, SAFE, 0.0).manual
    # A connected pad decides alone: the HUD's beat does not count while it is there.
    assert not read_deadman(pad(), none, hb, SAFE, 0.0).held
    assert read_deadman(None, none, hb, SAFE, 0.0) == Deadman(False, True, "hud")
    swapped = SafetyConfig(manual_button="a", autonomous_button="b")
    assert read_deadman(pad("b"), none, hb, swapped, 0.0).autonomous
    assert not read_deadman(pad("rb"), none, hb, swapped, 0.0).held


def test_a_pad_lost_while_held_is_reported_once() -> None:
    hb = HeartbeatSource()
    held = read_deadman(pad("rb"), Deadman(), hb, SAFE, 0.0)
    lost = read_deadman(pad(connected=False), held, hb, SAFE, 0.01)
    assert lost.gamepad_lost and not lost.held
    after = read_deadman(pad(connected=False), lost, hb, SAFE, 0.02)
    assert not after.gamepad_lost
    idle = read_deadman(pad(), Deadman(), hb, SAFE, 0.0)
    assert not read_deadman(pad(connected=False), idle, hb, SAFE, 0.01).gamepad_lost


def test_latch_holds_until_the_dead_man_is_released_after_the_fault() -> None:
    latch = FaultLatch()
    assert not latch.update([], held=True)  # held since boot: not armed
    assert latch.update([], held=False)
    assert latch.update([], held=True)
    assert not latch.update(["LiDAR scan 150 ms old"], held=True)
    assert not latch.update([], held=True)  # the fault is gone, the button never let go
    assert "LiDAR" in latch.state
    assert not latch.update(["still broken"], held=False)  # released during the fault
    assert latch.update([], held=False)
    assert latch.update([], held=True)


def test_battery_cells_detected_and_sag_filtered() -> None:
    assert [detect_cells(v) for v in (12.6, 11.1, 9.9, 16.8, 13.3, 8.4)] == [3, 3, 3, 4, 4, 2]
    clock = SteppedClock()
    guard = BatteryGuard(SAFE)
    for _ in range(100):
        guard.update(11.4, clock.now())
        clock.advance(0.02)
    assert guard.cells == 3 and not guard.warning
    for _ in range(15):  # a 0.3 s launch sags the pack to 3.3 V/cell
        guard.update(9.9, clock.now())
        clock.advance(0.02)
    assert not guard.cutoff and guard.per_cell > 3.6
    for _ in range(50):
        guard.update(11.4, clock.now())
        clock.advance(0.02)
    for _ in range(200):  # 4 s really empty
        guard.update(10.5, clock.now())
        clock.advance(0.02)
    assert guard.cutoff and guard.warning
    guard.update(12.0, clock.now())
    assert guard.cutoff  # a pack does not recharge while driving
    assert guard.state.startswith("cut-off")


def test_battery_warning_level_and_configured_cells() -> None:
    guard = BatteryGuard(SafetyConfig(battery_cells=4))
    guard.update(14.6, 0.0)  # 3.65 V/cell
    assert guard.cells == 4 and guard.warning and not guard.cutoff
    guard.update(math.nan, 0.1)
    assert guard.per_cell == pytest.approx(3.65)


def scan_with(points: list[tuple[float, float]]) -> Scan:
    """A 270° scan with nothing in range except a small object at each given (x, y) point
    (LiDAR frame): three adjacent beams, the fewest the emergency stop takes for a surface
    (``estop_min_beams``; a lone return is a stray)."""
    n = 1081
    inc = math.radians(270.0) / (n - 1)
    ranges = np.full(n, np.inf)
    for x, y in points:
        i = round((math.atan2(y, x) + math.radians(135.0)) / inc)
        for j in (i - 1, i, i + 1):
            ranges[j] = min(ranges[j], math.hypot(x, y))
    return Scan(ranges, -math.radians(135.0), inc, 0.0)


def estop(**changes: object) -> EmergencyStop:
    config = SAFE.model_copy(update={"emergency_stop": True, **changes})
    return EmergencyStop(config, CFG.car, CFG.lidar.mount_x)


def test_stopping_distance_is_v_squared_over_two_mu_g_plus_margin() -> None:
    assert stopping_distance(6.0, 0.9, 0.3) == pytest.approx(36 / (2 * 0.9 * 9.81) + 0.3)


def test_estop_triggers_inside_the_stopping_distance_only() -> None:
    clock = SteppedClock()
    stop = estop()
    reach = stopping_distance(4.0, 0.9, SAFE.estop_margin)  # ≈ 1.21 m past the bumper
    bumper = CFG.car.length / 2 - CFG.lidar.mount_x
    assert not stop.update(scan_with([(bumper + reach + 0.2, 0.0)]), 4.0, 0.9, clock.now())
    assert stop.update(scan_with([(bumper + reach - 0.2, 0.0)]), 4.0, 0.9, clock.now())
    assert "STOP" in stop.state
    # Beside the corridor (width/2 + side margin = 0.2 m) is not in the way.
    assert not estop().update(scan_with([(bumper + 0.5, 0.5)]), 4.0, 0.9, clock.now())
    # Crawling: no emergency stop (the driver's own speed profile handles parking).
    assert not estop().update(scan_with([(bumper + 0.1, 0.0)]), 0.2, 0.9, clock.now())
    assert not estop(emergency_stop=False).update(
        scan_with([(bumper + 0.1, 0.0)]), 4.0, 0.9, clock.now()
    )


def test_estop_holds_until_clear_for_the_hold_time() -> None:
    clock = SteppedClock()
    stop = estop(estop_hold=3.0)
    bumper = CFG.car.length / 2 - CFG.lidar.mount_x
    assert stop.update(scan_with([(bumper + 0.5, 0.0)]), 3.0, 0.9, clock.now())
    clock.advance(2.9)
    assert stop.update(scan_with([]), 0.0, 0.9, clock.now())
    clock.advance(0.2)
    assert not stop.update(scan_with([]), 0.0, 0.9, clock.now())


def test_estop_lets_the_car_steer_round_a_wall_at_turn_in() -> None:
    bumper = CFG.car.length / 2 - CFG.lidar.mount_x
    # The outer wall of a left-hander straight ahead: going straight on would hit it...
    wall = [(bumper + 0.7, y) for y in np.linspace(-2.0, 0.0, 60)]
    assert estop().update(scan_with(wall), 3.0, 0.9, 0.0, steering=0.0)
    # ...but the driver is turning in, and a tighter line within grip is free.
    assert not estop().update(scan_with(wall), 3.0, 0.9, 0.0, steering=0.1)
    # A small angle still bends the path: 0.011 rad moves it 0.16 m left over 3 m, so at
    # 7 m/s the edge of a wall on the right 3 m ahead is in the straight corridor only.
    ahead = [(bumper + 3.0, y) for y in np.linspace(-1.0, -0.05, 40)]
    assert estop().update(scan_with(ahead), 7.0, 0.9, 0.0, steering=0.0)
    assert not estop().update(scan_with(ahead), 7.0, 0.9, 0.0, steering=0.011)
    # Closed on every side within the stopping distance: nowhere to go.
    box = [(bumper + 0.7, y) for y in np.linspace(-1.5, 1.5, 80)]
    assert estop().update(scan_with(box), 3.0, 0.9, 0.0, steering=0.1)


def test_teleop_throttle_cap_brake_reverse_and_steering_limit() -> None:
    car = CFG.car
    full = manual_request(pad(right_trigger=1.0), 0.0, 0.9, car, SAFE, 0.0)
    assert full.speed == SAFE.manual_max_speed and full.steering == 0.0
    braking = manual_request(pad(left_trigger=1.0), 1.5, 0.9, car, SAFE, 0.0)
    assert braking.speed == 0.0
    reverse = manual_request(pad(left_trigger=0.5), 0.0, 0.9, car, SAFE, 0.0)
    assert reverse.speed == pytest.approx(-0.5 * SAFE.manual_reverse_speed)
    slow_left = manual_request(pad(left_x=-1.0), 0.5, 0.9, car, SAFE, 0.0)
    assert slow_left.steering == pytest.approx(car.max_steering_angle)
    fast_right = manual_request(pad(left_x=1.0), 6.0, 0.9, car, SAFE, 0.0)
    assert fast_right.steering == pytest.approx(-steering_limit(6.0, 0.9, car.wheelbase))
    crawl = manual_request(pad(right_trigger=1.0), 0.0, 0.9, car, SAFE, 0.0, cap=0.5)
    assert crawl.speed == 0.5
