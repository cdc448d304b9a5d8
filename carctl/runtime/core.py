"""The car's decisions, the same in every mode: one step per scan, one tick per 10 ms.

:class:`CarCore` holds the driver step, the safety supervisor and the control step, and
nothing that does I/O. The car's asyncio loops (:mod:`carctl.runtime.loops`) feed it the
device clients' newest values; the simulator's fast mode feeds it in-process devices on a
stepped clock; replay feeds it recorded scans. So every figure a simulated run reports —
laps, crashes, safety trips — comes out of the very code that brakes the car.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from carctl.config import Config
from carctl.hw.gamepad import GamepadState
from carctl.hw.vesc import VescState
from carctl.messages import DriveRequest, MotorCommand, Scan
from carctl.params import ParamStore
from carctl.pipeline.base import Driver, VehicleEstimate
from carctl.pipeline.step import ScanStepper, StepOutcome
from carctl.runtime.control import CONTROL_DT, Controller, ControlOutput
from carctl.safety import HeartbeatSource, SafetyInputs, Supervisor
from carctl.safety.events import SafetyEventLog, SafetyWatch
from carctl.safety.status import ControlStatus, DriveMode
from carctl.telemetry import TelemetryFrame
from carctl.telemetry.frame import driver_limit

log = logging.getLogger(__name__)

MotorSink = Callable[[MotorCommand], bool]
"""Hands one command to the VESC (or the simulated one); ``False`` if it could not."""


class CoreObserver(Protocol):
    """Told every step and tick, e.g. to record them (:class:`carctl.record.RunRecorder`).
    Both calls must be cheap and must never raise."""

    def on_step(
        self, step: int, scan: Scan, est: VehicleEstimate, outcome: StepOutcome
    ) -> None: ...

    def on_tick(
        self, pad: GamepadState | None, vesc: VescState | None, status: ControlStatus
    ) -> None: ...


StepHook = Callable[[int, Scan, VehicleEstimate, StepOutcome], None]


class OnStep:
    """A :class:`CoreObserver` that only wants the steps (tests, data collection, bench)."""

    def __init__(self, hook: StepHook) -> None:
        self.hook = hook

    def on_step(self, step: int, scan: Scan, est: VehicleEstimate, outcome: StepOutcome) -> None:
        self.hook(step, scan, est, outcome)

    def on_tick(
        self, pad: GamepadState | None, vesc: VescState | None, status: ControlStatus
    ) -> None:
        return None


@dataclass(frozen=True)
class Readings:
    """What the devices say at one control tick: their newest values with their stamps."""

    now: float
    scan: Scan | None = None
    vesc: VescState | None = None
    vesc_connected: bool = False
    pad: GamepadState | None = None


def finite_command(cmd: MotorCommand) -> bool:
    values = [cmd.servo, cmd.erpm, cmd.brake_current]
    return all(math.isfinite(v) for v in values if v is not None)


class CarCore:
    """Driver step, supervisor and control step; :meth:`on_scan` per scan, :meth:`tick`
    every ``CONTROL_DT``. It never raises for a driver's fault: that brakes and latches."""

    def __init__(
        self,
        config: Config,
        store: ParamStore,
        *,
        autodrive: bool = False,
        heartbeat: HeartbeatSource | None = None,
        driver: Driver | None = None,
        lockstep: bool = False,
    ) -> None:
        self.config = config
        self.store = store
        self.heartbeat = heartbeat or HeartbeatSource(config.safety.heartbeat_expiry)
        self.supervisor = Supervisor.from_config(
            config, autodrive=autodrive, heartbeat=self.heartbeat
        )
        self.controller = Controller(config.car)
        self.stepper = ScanStepper(
            config.car, store.current.general.driver, driver, lockstep=lockstep
        )
        self.observers: list[CoreObserver] = []
        self.watch = SafetyWatch()  # each trip once, as it happens (the HUD, safety_trips)
        self.request: DriveRequest | None = None
        self.stage_errors = 0
        self.stage_error = ""
        self.scan_steps = 0
        self.ticks = 0
        self.status = ControlStatus(DriveMode.LOCKED, "starting", 0.0, 0.0, False)

    @property
    def events(self) -> SafetyEventLog:
        return self.watch.log

    @property
    def driver(self) -> Driver:
        return self.stepper.driver

    def estimate(self, vesc: VescState | None, now: float) -> VehicleEstimate:
        """What the driver may know besides the scan: its commands, and the wheel speed
        while the VESC's reading is fresh."""
        fresh = vesc is not None and now - vesc.stamp <= self.config.safety.vesc_max_age
        return VehicleEstimate(
            speed=self.status.speed,
            steering=self.status.steering,
            measured_speed=vesc.speed if fresh and vesc is not None else None,
        )

    def on_scan(
        self, scan: Scan, vesc: VescState | None = None, est: VehicleEstimate | None = None
    ) -> StepOutcome:
        """One scan through the driver. Exceptions and non-finite requests are caught here,
        not only in the tick: the next scan could replace them before a tick sees them.
        ``est`` replaces the core's own estimate (a replay passes the recorded one)."""
        if est is None:
            est = self.estimate(vesc, scan.stamp)
        outcome = self.stepper.step(scan, self.store.current, est)
        self.scan_steps += 1
        for obs in self.observers:
            obs.on_step(self.scan_steps, scan, est, outcome)
        if outcome.request is None:
            self.request = None
            self.stage_error = f"{outcome.driver}: {outcome.error}"
            self.stage_errors += 1
        else:
            self.request = outcome.request
        return outcome

    def tick(self, readings: Readings, send: MotorSink) -> MotorCommand:
        """One control tick: the supervisor decides, the control step ramps, ``send``
        hands the command on. Whatever fails in between, a brake command is sent."""
        try:
            out, mode, reason, filters = self._decide(readings)
        except Exception as exc:  # the loop must keep braking whatever went wrong
            log.exception("control tick failed; braking")
            self.supervisor.report_fault(f"exception in the control loop: {exc}")
            cmd = self.brake(f"exception in the control loop: {exc}", readings.now, send)
            self.ticks += 1
            return cmd
        cmd = out.command
        sent = send(cmd)
        braking = cmd.brake_current is not None
        self.status = ControlStatus(
            mode, reason, out.speed, out.steering, sent, braking, readings.now, filters
        )
        self.ticks += 1
        for obs in self.observers:
            obs.on_tick(readings.pad, readings.vesc, self.status)
        return cmd

    def _decide(self, r: Readings) -> tuple[ControlOutput, DriveMode, str, dict[str, str]]:
        mu = self.store.current.general.dynamic_friction
        decision = self.supervisor.step(self._inputs(r, mu))
        self.watch.observe(r.now, self.supervisor, decision)
        req = decision.request
        out = self.controller.tick(req, mu, CONTROL_DT) if req else self.controller.brake()
        mode, reason = decision.mode, decision.reason
        if not finite_command(out.command):
            self.supervisor.report_fault("non-finite motor command")
            out = self.controller.brake()
            mode, reason = DriveMode.LOCKED, "non-finite motor command"
        return out, mode, reason, decision.filters

    def _inputs(self, r: Readings, mu: float) -> SafetyInputs:
        return SafetyInputs(
            now=r.now,
            pad=r.pad,
            scan=r.scan,
            vesc=r.vesc,
            vesc_connected=r.vesc_connected,
            request=self.request,
            stage_errors=self.stage_errors,
            stage_error=self.stage_error,
            speed=self.status.speed,
            steering=self.status.steering,
            mu=mu,
        )

    def brake(self, reason: str, now: float, send: MotorSink) -> MotorCommand:
        """Brake with the wheels straight, now, outside the tick (shutdown, a failed tick)."""
        out = self.controller.brake()
        sent = send(out.command)
        self.status = ControlStatus(
            DriveMode.LOCKED, reason, 0.0, 0.0, sent, True, now, self.status.filters
        )
        return out.command

    def telemetry_frame(self, now: float, vesc: VescState | None) -> TelemetryFrame:
        """What the car knows now: its commands, the driver's limit, the VESC."""
        status = self.status
        return TelemetryFrame(
            time=now,
            speed=status.speed,
            max_speed=driver_limit(self.request),
            steering=status.steering,
            erpm=vesc.erpm if vesc else 0.0,
            drive_mode=status.mode,
            safety=status.reason,
            v_in=vesc.v_in if vesc else None,
            speed_measured=vesc.speed if vesc else None,
        )
