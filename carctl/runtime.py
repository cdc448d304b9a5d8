"""The car's process: LiDAR → pipeline → request, and a 100 Hz control loop → VESC.

The same code runs on the car and against the simulator's fake devices. The control loop
is the only writer of motor commands and sends one every tick, also when nothing changes,
so the VESC's own timeout stays the last line of defence. What it sends is decided by the
safety supervisor (:mod:`carctl.safety`): without a held dead-man, on any fault, or while
a filter refuses, it brakes with the wheels straight.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from carctl.clock import Clock
from carctl.config import Config
from carctl.control import CONTROL_DT, Controller, ControlOutput
from carctl.errors import UsageError
from carctl.hw.gamepad import Gamepad
from carctl.hw.hokuyo import HokuyoClient
from carctl.hw.vesc import VescClient
from carctl.messages import DriveRequest, MotorCommand, Scan
from carctl.params import ParamStore
from carctl.pipeline.base import Driver, VehicleEstimate
from carctl.pipeline.step import ScanStepper
from carctl.recording import RunRecorder
from carctl.safety import Decision, HeartbeatSource, SafetyInputs, Supervisor
from carctl.safety.events import SafetyEvent, SafetyWatch
from carctl.telemetry import TelemetryFrame

log = logging.getLogger(__name__)

BRAKE_FLUSH = 0.02  # s between the last brake command and closing the devices


def driver_limit(request: DriveRequest | None) -> float:
    """The driver's speed limit as the seed logged it ("Maxspeed")."""
    if request is None:
        return 0.0
    return request.speed_limit if math.isfinite(request.speed_limit) else request.speed


def finite_command(cmd: MotorCommand) -> bool:
    values = [cmd.servo, cmd.erpm, cmd.brake_current]
    return all(math.isfinite(v) for v in values if v is not None)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class ControlStatus:
    """What the control loop did in its last tick and why (for telemetry and the HUD)."""

    mode: str  # LOCKED, MANUAL or AUTONOMOUS
    reason: str
    speed: float
    steering: float
    sent: bool
    braking: bool = True
    time: float = 0.0
    filters: dict[str, str] = field(default_factory=dict)  # each safety filter's state


class Runtime:
    """Owns the device clients, the pipeline task and the control task."""

    def __init__(
        self,
        config: Config,
        store: ParamStore,
        clock: Clock,
        *,
        autodrive: bool = False,
        lidar: HokuyoClient | None = None,
        vesc: VescClient | None = None,
        gamepad: Gamepad | None = None,
    ) -> None:
        if autodrive and not is_loopback(config.lidar.host):
            # Safety rule 4: a dead-man nobody holds exists only against the simulator.
            raise UsageError("autodrive", "lidar.host", "autodrive is for the simulator only")
        self.config = config
        self.store = store
        self.clock = clock
        self.autodrive = autodrive
        self.lidar = lidar or HokuyoClient.from_config(config.lidar, clock)
        self.vesc = vesc or VescClient.from_config(config, clock)
        self.gamepad = gamepad or Gamepad(config.gamepad, clock)
        self.heartbeat = HeartbeatSource(config.safety.heartbeat_expiry)
        self.supervisor = Supervisor.from_config(
            config, autodrive=autodrive, heartbeat=self.heartbeat
        )
        self.safety_watch = SafetyWatch()
        self.controller = Controller(config.car)
        self.stepper = ScanStepper(config.car, store.current.general.driver)
        self.recorder = RunRecorder(config, store, clock.now)
        self.recorder.driver_fresh = lambda: self.stepper.steps_since_reset == 0
        self.scan_steps = 0
        self.request: DriveRequest | None = None
        self.stage_errors = 0
        self.stage_error = ""
        self.status = ControlStatus("LOCKED", "starting", 0.0, 0.0, False)
        self.ticks = 0
        self._tasks: list[asyncio.Task[None]] = []
        self._stopped = False

    async def start(self) -> None:
        await self.lidar.start()
        await self.vesc.start()
        await self.gamepad.start()
        self._tasks = [
            asyncio.create_task(self._pipeline(), name="pipeline"),
            asyncio.create_task(self._control(), name="control loop"),
        ]

    async def stop(self) -> None:
        """Brake first, then stop the loops and the devices; safe to call twice."""
        if self._stopped:
            return
        self._stopped = True
        self._brake_now("stopping")
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._brake_now("stopped")
        # Real time, not the clock: the serial link (and a fake's pty reader) must get the
        # brake frame out before the port closes, stepped clock or not.
        await asyncio.sleep(BRAKE_FLUSH)
        await asyncio.gather(self.lidar.stop(), self.gamepad.stop())
        await self.vesc.close()
        await asyncio.to_thread(self.recorder.close)  # the car is braked: finish the file

    def _brake_now(self, reason: str) -> None:
        out = self.controller.brake()
        sent = self.vesc.send(out.command)
        self.status = ControlStatus(
            "LOCKED", reason, 0.0, 0.0, sent, True, self.clock.now(), self.status.filters
        )

    def telemetry_frame(self) -> TelemetryFrame:
        """What the car knows now, for telemetry: commands, the driver's limit, the VESC."""
        vesc = self.vesc.latest
        status = self.status
        return TelemetryFrame(
            time=self.clock.now(),
            speed=status.speed,
            max_speed=driver_limit(self.request),
            steering=status.steering,
            erpm=vesc.erpm if vesc else 0.0,
            drive_mode=status.mode,
            safety=status.reason,
            v_in=vesc.v_in if vesc else None,
            speed_measured=vesc.speed if vesc else None,
        )

    @property
    def driver(self) -> Driver:
        return self.stepper.driver

    # --- what the HUD reads (carctl.web.car_view.CarView) ----------------------------------

    def safety_filters(self) -> Mapping[str, str]:
        return self.status.filters

    def latest_scan(self) -> Scan | None:
        return self.lidar.latest

    def latest_request(self) -> DriveRequest | None:
        return self.request

    def hold_deadman(self, client: str, now: float) -> bool:
        return self.heartbeat.beat(client, now)

    def release_deadman(self, client: str) -> None:
        self.heartbeat.release(client)

    def record_switch(self) -> RunRecorder:
        return self.recorder

    def safety_events(self) -> Sequence[SafetyEvent]:
        return self.safety_watch.log

    async def _pipeline(self) -> None:
        while True:
            scan = await self.lidar.next_scan()
            est = VehicleEstimate(speed=self.status.speed, steering=self.status.steering)
            # Exceptions and non-finite requests are caught here, not only in the control
            # tick: the next scan could replace them before a late tick ever sees them.
            outcome = self.stepper.step(scan, self.store.current, est)
            self.scan_steps += 1
            self.recorder.on_step(self.scan_steps, scan, est, outcome)
            if outcome.request is None:
                self.request = None
                self.stage_error = f"{outcome.driver}: {outcome.error}"
                self.stage_errors += 1
                continue
            self.request = outcome.request

    def _inputs(self) -> SafetyInputs:
        return SafetyInputs(
            now=self.clock.now(),
            pad=self.gamepad.latest,
            scan=self.lidar.latest,
            vesc=self.vesc.latest,
            vesc_connected=self.vesc.connected,
            request=self.request,
            stage_errors=self.stage_errors,
            stage_error=self.stage_error,
            speed=self.status.speed,
            steering=self.status.steering,
            mu=self.store.current.general.dynamic_friction,
        )

    def _tick(self) -> None:
        decision: Decision = self.supervisor.step(self._inputs())
        self.safety_watch.observe(self.clock.now(), self.supervisor, decision)
        req = decision.request
        mu = self.store.current.general.dynamic_friction
        out: ControlOutput = (
            self.controller.tick(req, mu, CONTROL_DT) if req else self.controller.brake()
        )
        mode, reason = decision.mode, decision.reason
        if not finite_command(out.command):
            self.supervisor.report_fault("non-finite motor command")
            out = self.controller.brake()
            mode, reason = "LOCKED", "non-finite motor command"
        sent = self.vesc.send(out.command)
        braking = out.command.brake_current is not None
        self.status = ControlStatus(
            mode,
            reason,
            out.speed,
            out.steering,
            sent,
            braking,
            self.clock.now(),
            decision.filters,
        )
        self.recorder.on_tick(self.gamepad.latest, self.vesc.latest, self.status)

    async def _control(self) -> None:
        next_tick = self.clock.now()
        while True:
            try:
                self._tick()
            except Exception as exc:  # the loop must keep braking whatever went wrong
                log.exception("control tick failed; braking")
                self.supervisor.report_fault(f"exception in the control loop: {exc}")
                self._brake_now(f"exception in the control loop: {exc}")
            self.ticks += 1
            next_tick += CONTROL_DT
            delay = next_tick - self.clock.now()
            if delay < -CONTROL_DT:
                next_tick = self.clock.now()  # fell behind: do not burst to catch up
                delay = 0.0
            await self.clock.sleep(delay)
