"""The calibration drive as a run: the script on the car's core, watched and recorded.

Whatever drives the script — the car (``carctl calibrate``) or the simulator
(``carctl sim --calibrate``, :mod:`carctl.stack.calibrate_sim`) — it runs as a driver
under the car's supervisor, and
:class:`CalibrationWatch` ends it the moment the supervisor takes over: a released
dead-man, any fault, an emergency stop. A calibration is never resumed half-way; the
operator starts it again. Nothing here loads the simulator: the car uses it.
"""

from __future__ import annotations

from collections.abc import Callable

from carctl.hw.gamepad import GamepadState
from carctl.hw.vesc import VescState
from carctl.messages import Scan
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.calibration import CalibrationDriver
from carctl.pipeline.step import StepOutcome
from carctl.runtime.core import CarCore
from carctl.safety.events import SafetyEventLog
from carctl.safety.status import ControlStatus, DriveMode


class CalibrationWatch:
    """A :class:`~carctl.runtime.core.CoreObserver` that aborts the script when the
    supervisor brakes it: the dead-man let go, a fault, an emergency stop."""

    def __init__(
        self,
        driver: CalibrationDriver,
        events: SafetyEventLog,
        forget: Callable[[], None] = lambda: None,
    ) -> None:
        """``forget``: drop the script's last request, so a dead-man pressed again before
        the next scan finds nothing to drive with."""
        self.driver = driver
        self.events = events
        self.forget = forget
        self.armed = False  # once the script drove: braking before it is only waiting
        self.ticks = 0
        self.stopped_at_tick: int | None = None  # the tick the abort happened at
        self._seen = len(events)

    def on_step(self, step: int, scan: Scan, est: VehicleEstimate, outcome: StepOutcome) -> None:
        return None

    def on_tick(
        self, pad: GamepadState | None, vesc: VescState | None, status: ControlStatus
    ) -> None:
        self.ticks += 1
        new = [e for e in self.events.since(self._seen) if e.trips]
        self._seen = len(self.events)
        if self.driver.status.finished:
            return
        if status.mode == DriveMode.AUTONOMOUS and not new:
            self.armed = True
            return
        if not self.armed:
            return
        why = new[0].reason if new else status.reason
        self.driver.abort(f"stopped by the supervisor ({status.mode}: {why})")
        self.forget()
        self.stopped_at_tick = self.ticks


def watch(core: CarCore, driver: CalibrationDriver) -> CalibrationWatch:
    """Watch the script ``core`` drives with."""

    def forget() -> None:
        core.request = None

    w = CalibrationWatch(driver, core.events, forget)
    core.observers.append(w)
    return w
