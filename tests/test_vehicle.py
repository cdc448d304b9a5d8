from __future__ import annotations

import math

import pytest

from carctl.config import Config
from carctl.messages import MotorCommand
from carctl.sim.vehicle import G, Vehicle

CFG = Config()


def _run(v: Vehicle, cmd: MotorCommand, seconds: float, dt: float = 0.002) -> None:
    v.command(cmd)
    for _ in range(round(seconds / dt)):
        v.step(dt)


def test_acceleration_is_limited_by_motor_and_friction() -> None:
    car = CFG.car
    grip = CFG.sim.tyres.rear_grip  # the rear axle's extra grip adds to the traction limit
    for mu, limit in ((0.9, CFG.sim.motor_accel_max), (0.3, 0.3 * G * grip)):
        v = Vehicle(car, CFG.sim, mu)
        _run(v, MotorCommand(servo=car.servo_center, erpm=car.speed_to_erpm(8.0)), 0.3)
        assert 0.0 < v.state.vx / (0.3 - CFG.sim.actuation_delay) <= limit * 1.02


def test_top_speed_comes_from_max_erpm() -> None:
    car = CFG.car
    v = Vehicle(car, CFG.sim)
    _run(v, MotorCommand(servo=car.servo_center, erpm=1e9), 6.0)
    assert v.state.vx == pytest.approx(car.top_speed, rel=0.05)
    assert v.state.vx <= car.top_speed


def test_brake_current_stops_and_does_not_reverse() -> None:
    car = CFG.car
    v = Vehicle(car, CFG.sim)
    _run(v, MotorCommand(servo=car.servo_center, erpm=car.speed_to_erpm(4.0)), 2.0)
    _run(v, MotorCommand(servo=car.servo_center, brake_current=car.max_brake_current), 2.0)
    assert v.state.vx == pytest.approx(0.0, abs=1e-6)


def test_servo_rate_limit_and_delay() -> None:
    car = CFG.car
    v = Vehicle(car, CFG.sim)
    v.command(MotorCommand(servo=car.steering_to_servo(0.4), brake_current=0.0))
    v.step(CFG.sim.actuation_delay / 2)
    assert v.state.steering == 0.0  # not yet: actuation delay
    for _ in range(10):
        v.step(0.002)
    assert 0.0 < v.state.steering <= CFG.sim.servo_rate * 0.02 + 1e-9


def test_low_speed_circle_matches_kinematic_radius() -> None:
    car = CFG.car
    v = Vehicle(car, CFG.sim)
    delta = 0.3
    _run(v, MotorCommand(servo=car.steering_to_servo(delta), erpm=car.speed_to_erpm(0.4)), 5.0)
    lr = car.wheelbase - car.cg_to_front_axle
    beta = math.atan(lr * math.tan(delta) / car.wheelbase)
    radius = car.wheelbase / (math.tan(delta) * math.cos(beta))
    speed = math.hypot(v.state.vx, v.state.vy)
    assert speed / v.state.yaw_rate == pytest.approx(radius, rel=0.05)


def test_lateral_demand_beyond_friction_slides() -> None:
    car = CFG.car
    mu = 0.5
    v = Vehicle(car, CFG.sim, mu)
    _run(v, MotorCommand(servo=car.servo_center, erpm=car.speed_to_erpm(5.0)), 3.0)
    # Full lock at 5 m/s asks for v^2 / r = 25 / 0.56 m/s^2: far beyond mu g = 4.9.
    v.command(MotorCommand(servo=car.steering_to_servo(0.5), erpm=car.speed_to_erpm(5.0)))
    dt = 0.002
    slid = False
    lateral = []
    for _ in range(500):
        vy0 = v.state.vy
        v.step(dt)
        s = v.state
        lateral.append((s.vy - vy0) / dt + s.vx * s.yaw_rate)
        slid = slid or s.sliding
    assert slid
    # Averaged over 50 ms, the tyres never deliver more than friction allows.
    window = 25
    averaged = [abs(sum(lateral[i : i + window]) / window) for i in range(len(lateral) - window)]
    assert max(averaged) <= mu * G * CFG.sim.tyres.rear_grip * 1.05


def test_a_command_acts_exactly_its_delay_after_it_was_sent() -> None:
    # A delay that is no multiple of the 2 ms sub-step: the sub-step it falls due in is
    # cut there, so 2 ms steps give the speed a near-continuous run gives (rounding to
    # the sub-step's start, as the simulator once did, was 7.6 mm/s off here).
    sim = CFG.sim.model_copy(update={"actuation_delay": 0.0171})
    car = CFG.car
    cmd = MotorCommand(servo=car.servo_center, erpm=car.speed_to_erpm(8.0))
    speeds = []
    for dt in (0.002, 1e-5):
        v = Vehicle(car, sim)
        v.command(cmd)
        v.advance(round(0.03 / dt), dt)
        speeds.append(v.state.vx)
    assert speeds[1] == pytest.approx(sim.motor_accel_max * (0.03 - 0.0171), rel=0.05)
    assert abs(speeds[0] - speeds[1]) < 2e-4
