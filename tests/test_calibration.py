"""The calibration drive in the fast simulator: its hard speed and distance limits hold
against the true car, a released dead-man or any fault ends it in the same control tick
(the command of that tick brakes) and it never resumes, and its own watch of the car's
speed ends it when the wheels run away."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from carctl.config import Config
from carctl.hw.gamepad import GamepadState
from carctl.messages import MotorCommand, Scan
from carctl.params import CalibrationParams, LiveParams, ParamStore
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.calibration import CalibrationDriver, Phase, free_distance
from carctl.runtime.core import Readings
from carctl.safety.status import DriveMode
from carctl.sim.track import load_track
from carctl.sim.world import World
from carctl.stack.calibrate import watch
from carctl.stack.calibrate_sim import simulate_calibration
from carctl.stack.fast import FastStack

CFG = Config()


def _store(**limits: float) -> ParamStore:
    store = ParamStore(LiveParams())
    store.update({f"calibration.{k}": v for k, v in limits.items()}, "test")
    return store


def test_the_drive_stays_inside_its_speed_and_distance_limits(tmp_path: Path) -> None:
    world = World(load_track("arena"), CFG, seed=3)
    store = _store(calib_max_speed=2.4, calib_max_distance=40.0)
    record = tmp_path / "cal.mcap"
    result = simulate_calibration(world, CFG, store, record)
    assert not result.crashed and result.safety_trips == 0
    # The script asks for no more than the limit; the speed loop may overshoot it a little.
    assert result.v_max <= 2.4 + 0.1
    # Past the distance limit the car only brakes: at most its stopping distance more.
    assert result.outcome.startswith("distance limit") or result.completed, result.outcome
    assert result.distance <= 40.0 + 2.4**2 / (2 * 3.0)
    assert record.stat().st_size > 0


class _Pad:
    """A gamepad whose autonomous dead-man the test holds or lets go of."""

    def __init__(self) -> None:
        self.held = True

    def state(self, now: float) -> GamepadState:
        buttons = frozenset({CFG.safety.autonomous_button}) if self.held else frozenset()
        return GamepadState(connected=True, stamp=now, buttons=buttons)


def _stack_with_pad(pad: _Pad) -> tuple[FastStack, CalibrationDriver, list[MotorCommand]]:
    """The script in fast mode, the dead-man from ``pad``; every tick's command kept."""
    world = World(load_track("arena"), CFG, seed=5)
    store = _store()
    store.set("general.driver", "calibrate", "test")
    driver = CalibrationDriver(CFG.car)
    stack = FastStack(world, CFG, store, driver=driver)
    watch(stack.core, driver)
    pilot = stack.pilot
    sent: list[MotorCommand] = []

    def on_tick(w: World, dt: float) -> MotorCommand:
        readings = Readings(
            now=w.time,
            scan=pilot.lidar.latest,
            vesc=pilot.vesc.poll(),
            vesc_connected=True,
            pad=pad.state(w.time),
        )
        cmd = stack.core.tick(readings, lambda c: True)
        sent.append(cmd)
        return cmd

    pilot.on_tick = on_tick  # type: ignore[method-assign]
    return stack, driver, sent


def test_a_released_deadman_brakes_in_the_same_tick_and_ends_the_drive() -> None:
    pad = _Pad()
    stack, driver, sent = _stack_with_pad(pad)
    session = stack.session(1_000, track_name="arena", max_sim_time=60.0, watch_progress=False)
    while driver.status.phase != Phase.STRAIGHT and not session.done:
        session.step()
    assert driver.status.phase == Phase.STRAIGHT, session.ended
    while stack.world.state.vx < 2.0 and not session.done:
        session.step()
    assert sent[-1].erpm is not None and sent[-1].erpm > 0  # driving
    assert stack.core.status.mode == DriveMode.AUTONOMOUS
    pad.held = False
    before = len(sent)
    while len(sent) == before:
        session.step()
    # The first tick after the release: a brake command, and the script is over.
    assert sent[before].brake_current is not None and sent[before].erpm is None
    assert stack.core.status.mode != DriveMode.AUTONOMOUS
    assert driver.status.finished
    assert "stopped by the supervisor" in driver.status.outcome
    # Holding the dead-man again does not resume it: the script only asks to stand.
    pad.held = True
    t_end = stack.world.time + 2.0
    while stack.world.time < t_end and not session.done:
        session.step()
    assert abs(stack.world.state.vx) < 0.05
    moving = [
        (i, c) for i, c in enumerate(sent[before:]) if c.erpm is not None and abs(c.erpm) >= 1.0
    ]
    assert not moving, moving[:5]
    stack.close()


def test_a_fault_ends_the_drive_in_the_tick_it_is_found() -> None:
    pad = _Pad()
    stack, driver, sent = _stack_with_pad(pad)
    session = stack.session(1_000, track_name="arena", max_sim_time=60.0, watch_progress=False)
    while stack.world.state.vx < 1.0 and not session.done:
        session.step()
    stack.core.supervisor.report_fault("injected by the test")
    before = len(sent)
    while len(sent) == before:
        session.step()
    assert sent[before].brake_current is not None
    assert driver.status.finished and "injected by the test" in driver.status.outcome
    stack.close()


def _scan(stamp: float, ranges: float = 8.0) -> Scan:
    n = 1081
    return Scan(
        ranges=np.full(n, ranges),
        angle_min=-math.radians(135.0),
        angle_increment=math.radians(270.0) / (n - 1),
        stamp=stamp,
    )


def test_the_script_ends_the_drive_when_the_wheels_run_too_fast() -> None:
    driver = CalibrationDriver(CFG.car)
    params = LiveParams()
    limit = params.calibration.calib_max_speed
    t = 0.0
    req = None
    for _ in range(20):  # 0.5 s: standing, with a room of 8 m all round
        req = driver.step(_scan(t), params, VehicleEstimate(0.0, 0.0, measured_speed=0.0))
        t += 0.025
    fast = VehicleEstimate(limit + 0.8, 0.0, measured_speed=limit + 0.8)
    for _ in range(6):  # 0.15 s too fast: more than the 0.1 s it tolerates
        req = driver.step(_scan(t), params, fast)
        t += 0.025
    assert driver.status.finished
    assert driver.status.outcome.startswith("speed limit")
    assert req is not None and req.speed == 0.0


def test_no_request_is_ever_above_the_speed_limit() -> None:
    params = LiveParams(calibration=CalibrationParams(calib_max_speed=1.0, calib_first_speed=1.5))
    driver = CalibrationDriver(CFG.car)
    t = 0.0
    for i in range(400):
        speed = min(1.0, 0.05 * i)
        est = VehicleEstimate(speed, 0.0, measured_speed=speed)
        req = driver.step(_scan(t, 30.0), params, est)
        assert req.speed <= 1.0 / driver.status.speed_scale + 1e-9
        t += 0.025


def test_free_distance_along_an_arc_and_straight() -> None:
    pts = np.array([[3.0, 0.1], [5.0, 2.0]])
    assert free_distance(pts, 0.0, 0.2) == 3.0
    assert math.isinf(free_distance(pts, 0.0, 0.05))
    # A point on a 2 m circle to the left, a quarter turn ahead.
    on = np.array([[2.0, 2.0]])
    assert abs(free_distance(on, 0.5, 0.1) - math.pi) < 1e-9
