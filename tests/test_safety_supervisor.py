"""The supervisor's rule book on the stepped clock: faults brake and latch, manual wins,
the battery refuses autonomous, only a fresh press moves the car after a fault."""

from __future__ import annotations

import math

import numpy as np

from carctl.clock import SteppedClock
from carctl.config import Config
from carctl.hw.gamepad import GamepadState
from carctl.hw.vesc import VescState
from carctl.messages import DriveRequest, Scan
from carctl.safety import SafetyInputs, Supervisor

CFG = Config()


class Bench:
    """Fresh inputs at every step unless a test makes one stale or broken."""

    def __init__(self, *, autodrive: bool = False) -> None:
        self.clock = SteppedClock(100.0)
        self.sup = Supervisor.from_config(CFG, autodrive=autodrive)
        self.buttons: frozenset[str] = frozenset()
        self.pad_connected = True
        self.scan_stamp: float | None = None
        self.vesc_stamp: float | None = None
        self.v_in = 12.0
        self.fault = 0
        self.request: DriveRequest | None = DriveRequest(3.0, 0.0, 0.0)
        self.errors = 0
        self.lidar_alive = True
        self.vesc_alive = True

    def step(self, dt: float = 0.01, **changes: object) -> tuple[str, str, DriveRequest | None]:
        self.clock.advance(dt)
        now = self.clock.now()
        if self.lidar_alive:
            self.scan_stamp = now
        if self.vesc_alive:
            self.vesc_stamp = now
        scan = None
        if self.scan_stamp is not None:
            scan = Scan(np.full(1081, np.inf), -2.356, 0.00436, self.scan_stamp)
        vesc = None
        if self.vesc_stamp is not None:
            vesc = VescState(
                0, 0, self.v_in, 0, 0, 0, 30, 30, 0, 0, 0, 0, self.fault, self.vesc_stamp
            )
        pad = GamepadState(self.pad_connected, now, buttons=self.buttons, right_trigger=1.0)
        inp = SafetyInputs(
            now=now,
            pad=pad,
            scan=scan,
            vesc=vesc,
            vesc_connected=True,  # silent but open: only the age tells
            request=self.request,
            stage_errors=self.errors,
            stage_error="ZeroDivisionError",
        )
        for name, value in changes.items():
            inp = inp.__class__(**{**inp.__dict__, name: value})
        d = self.sup.step(inp)
        return d.mode, d.reason, d.request

    def hold(self, *buttons: str) -> None:
        self.buttons = frozenset(buttons)


def armed(b: Bench, *buttons: str) -> None:
    b.hold()
    b.step()
    b.hold(*buttons)


def test_locked_until_pressed_after_start_and_manual_wins() -> None:
    b = Bench()
    b.hold("rb")  # held since boot: not armed
    assert b.step()[0] == "LOCKED"
    armed(b, "rb")
    mode, _, req = b.step()
    assert mode == "AUTONOMOUS" and req is not None and req.speed == 3.0
    b.hold("rb", "lb")
    mode, _, req = b.step()
    assert mode == "MANUAL" and req is not None and req.speed == CFG.safety.manual_max_speed
    b.hold()
    assert b.step()[0] == "LOCKED"


def test_every_fault_brakes_and_needs_a_fresh_press() -> None:
    def lidar(b: Bench, on: bool) -> None:
        b.lidar_alive = on

    def vesc(b: Bench, on: bool) -> None:
        b.vesc_alive = on

    def vesc_fault(b: Bench, on: bool) -> None:
        b.fault = 0 if on else 2

    def driver(b: Bench, on: bool) -> None:
        b.errors += 0 if on else 1

    def nan(b: Bench, on: bool) -> None:
        b.request = DriveRequest(3.0 if on else math.nan, 0.0, 0.0)

    cases = [
        (lidar, "LiDAR scan", 0.11),
        (vesc, "VESC state", 0.21),
        (vesc_fault, "VESC fault", 0.0),
        (driver, "pipeline fault", 0.0),
        (nan, "non-finite", 0.0),
    ]
    for inject, reason, delay in cases:
        b = Bench()
        armed(b, "rb")
        assert b.step()[0] == "AUTONOMOUS"
        inject(b, False)
        mode, why, req = b.step(dt=delay or 0.01)
        assert (mode, req) == ("LOCKED", None) and reason in why, (reason, why)
        inject(b, True)
        for _ in range(20):  # recovered, still held: stays braked
            mode, why, req = b.step()
            assert req is None and "press the dead-man again" in why
        armed(b, "rb")
        assert b.step()[0] == "AUTONOMOUS"


def test_a_pad_lost_while_held_latches() -> None:
    b = Bench()
    armed(b, "lb")
    assert b.step()[0] == "MANUAL"
    b.pad_connected = False
    mode, why, _ = b.step()
    assert mode == "LOCKED" and "gamepad lost" in why
    assert b.sup.last_fault.startswith("gamepad lost")


def test_battery_cut_off_refuses_autonomous_and_manual_crawls() -> None:
    b = Bench()
    armed(b, "rb")
    assert b.step()[0] == "AUTONOMOUS"
    b.v_in = 10.5  # 3.5 V/cell, sustained
    reasons = {b.step(dt=0.05)[1] for _ in range(120)}
    assert "battery at cut-off" in reasons
    assert b.step()[0] == "LOCKED"
    armed(b, "rb")
    assert b.step()[1] == "battery at cut-off: autonomous refused"
    armed(b, "lb")
    mode, why, req = b.step()
    assert mode == "MANUAL" and "crawl" in why and req is not None
    assert req.speed == CFG.safety.crawl_speed


def test_waiting_for_devices_does_not_latch_and_autodrive_rearms() -> None:
    b = Bench(autodrive=True)
    b.pad_connected = False
    b.lidar_alive = False
    assert b.step()[1] == "waiting for the LiDAR"
    b.lidar_alive = True
    assert b.step()[0] == "AUTONOMOUS"
    b.lidar_alive = False
    assert b.step(dt=0.2)[0] == "LOCKED"
    b.lidar_alive = True  # the simulator's stand-in operator presses again at once
    assert b.step()[0] == "AUTONOMOUS"


def test_hud_heartbeat_drives_only_without_a_pad() -> None:
    b = Bench()
    b.pad_connected = False
    b.step()
    b.sup.heartbeat.beat("browser", b.clock.now())
    assert b.step()[:2] == ("AUTONOMOUS", "hud")
    assert b.step(dt=0.25)[0] == "LOCKED"  # beats stopped: expired
    b.pad_connected = True
    b.sup.heartbeat.beat("browser", b.clock.now())
    assert b.step()[0] == "LOCKED"  # a connected pad decides
