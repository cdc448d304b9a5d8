"""Safety events from the supervisor's ticks, on the stepped clock: one event per thing
that happened (not per tick it lasted), of the right kind, with the reason."""

from __future__ import annotations

import numpy as np
import pytest

from carctl.messages import Scan
from carctl.safety import SafetyInputs
from carctl.safety.events import SafetyEvent, SafetyEventKind, SafetyEventLog, SafetyWatch
from carctl.safety.supervisor import Decision
from tests.test_safety_supervisor import Bench, armed


class Watched(Bench):
    """The supervisor's bench with a SafetyWatch after every tick, as the runtime does."""

    def __init__(self) -> None:
        super().__init__()
        self.watch = SafetyWatch()
        step = self.sup.step

        def watched(inp: SafetyInputs) -> Decision:
            decision = step(inp)
            self.watch.observe(inp.now, self.sup, decision)
            return decision

        self.sup.step = watched  # type: ignore[method-assign]

    def kinds(self) -> list[SafetyEventKind]:
        return [e.kind for e in self.watch.log]


def test_a_lasting_fault_is_one_event_and_a_new_one_another() -> None:
    b = Watched()
    armed(b, "rb")
    for _ in range(5):
        b.step()
    b.lidar_alive = False
    for _ in range(50):  # half a second of stale scans
        b.step()
    assert b.kinds() == [SafetyEventKind.FAULT]
    assert "scan" in b.watch.log[0].reason.lower()
    b.lidar_alive = True
    for _ in range(5):
        b.step()
    b.vesc_alive = False
    for _ in range(50):
        b.step()
    assert b.kinds() == [SafetyEventKind.FAULT, SafetyEventKind.FAULT]
    assert "vesc" in b.watch.log[1].reason.lower()
    assert b.watch.log[0].time < b.watch.log[1].time


def test_the_emergency_stop_is_an_event() -> None:
    b = Watched()
    armed(b, "rb")
    b.step()
    ranges = np.full(1081, np.inf)
    ranges[500:580] = 0.5  # a box half a metre ahead
    stamp = b.clock.now() + 0.01
    wall = b.step(speed=3.0, scan=Scan(ranges, -2.356, 0.00436, stamp))
    assert wall[0] == "AUTONOMOUS" and wall[2] is None  # braking for it
    assert b.kinds() == [SafetyEventKind.ESTOP]
    assert "STOP" in b.watch.log[0].reason


def test_a_draining_battery_warns_then_cuts_off() -> None:
    b = Watched()
    armed(b, "rb")
    b.step()
    b.v_in = 10.6  # 3.53 V per cell on 3S: below the warning and the cut-off
    for _ in range(400):  # 4 s: the filter follows, the sustain time passes
        b.step()
    # The cut-off latches the car as a fault too; one event says it, not two.
    assert b.kinds() == [SafetyEventKind.BATTERY_LOW, SafetyEventKind.BATTERY_CUTOFF]
    assert [e.trips for e in b.watch.log] == [False, True]  # a warning is not a trip
    assert b.watch.log[0].reason.startswith("low")
    assert b.watch.log[1].reason.startswith("cut-off")
    assert b.sup.latch.reason == "battery at cut-off"


def test_a_silent_hud_is_a_lost_deadman_a_let_go_is_not() -> None:
    b = Watched()
    b.pad_connected = False
    hb = b.sup.heartbeat
    b.step()
    for _ in range(20):  # held for 0.2 s, then let go properly
        hb.beat("hud-1", b.clock.now())
        b.step()
    hb.release("hud-1")
    for _ in range(30):
        b.step()
    assert b.kinds() == []
    for _ in range(20):  # held again, then the browser goes silent
        hb.beat("hud-1", b.clock.now())
        b.step()
    for _ in range(30):
        b.step()
    assert b.kinds() == [SafetyEventKind.DEADMAN_LOST]
    assert "hud-1" in b.watch.log[0].reason and "silent" in b.watch.log[0].reason


def test_a_gamepad_lost_while_held_is_a_lost_deadman() -> None:
    b = Watched()
    armed(b, "rb")
    for _ in range(5):
        b.step()
    b.pad_connected = False
    for _ in range(5):
        b.step()
    assert b.kinds()[0] is SafetyEventKind.DEADMAN_LOST
    assert "gamepad lost" in b.watch.log[0].reason


def test_the_log_is_append_only_and_bounded() -> None:
    log = SafetyEventLog(limit=10)
    for i in range(35):
        log.append(SafetyEvent(float(i), SafetyEventKind.FAULT, f"f{i}"))
    assert len(log) == 35  # indices keep counting
    assert log[34].reason == "f34" and log[-1].reason == "f34"
    assert log.first >= 15  # the oldest were forgotten
    with pytest.raises(IndexError):
        log[0]
    assert [e.reason for e in log[30:]] == ["f30", "f31", "f32", "f33", "f34"]
    assert [e.reason for e in log[0 : log.first + 1]] == [f"f{log.first}"]  # forgotten: skipped
    assert len(list(log)) == 35 - log.first
