"""The car's process: LiDAR → per-scan step, and a 100 Hz control loop → VESC.

The same code runs on the car and against the simulator's fake devices. The control loop
is the only writer of motor commands and sends one every tick, also when nothing changes,
so the VESC's own timeout stays the last line of defence. What it sends is decided by
:class:`carctl.runtime.core.CarCore` — the supervisor and the control step every mode
shares: without a held dead-man, on any fault, or while a filter refuses, it brakes with
the wheels straight.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import logging
from collections.abc import Mapping, Sequence

from carctl.clock import Clock
from carctl.config import Config
from carctl.errors import UsageError
from carctl.hw.gamepad import Gamepad
from carctl.hw.hokuyo import HokuyoClient
from carctl.hw.vesc import VescClient
from carctl.messages import DriveRequest, MotorCommand, Scan
from carctl.params import ParamStore
from carctl.pipeline.base import Driver
from carctl.record.recorder import RunRecorder
from carctl.runtime.control import CONTROL_DT
from carctl.runtime.core import CarCore, Readings
from carctl.safety import HeartbeatSource, Supervisor
from carctl.safety.events import SafetyEvent
from carctl.safety.status import ControlStatus
from carctl.telemetry import TelemetryFrame

log = logging.getLogger(__name__)

BRAKE_FLUSH = 0.02  # s between the last brake command and closing the devices


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Runtime:
    """The device clients and the two loops (pipeline, control) around one :class:`CarCore`."""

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
        recorder: RunRecorder | None = None,
        driver: Driver | None = None,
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
        self.core = CarCore(config, store, autodrive=autodrive, driver=driver)
        # Always there, so the gamepad's record button and the HUD can start one any time.
        self.recorder = recorder or RunRecorder(config, store, clock.now)
        self.recorder.driver_fresh = lambda: self.core.stepper.steps_since_reset == 0
        self.core.observers.append(self.recorder)
        self._tasks: list[asyncio.Task[None]] = []
        self._started = False
        self._stopped = False

    # --- what the HUD, the systemd monitor and telemetry read -------------------------------

    @property
    def heartbeat(self) -> HeartbeatSource:
        return self.core.heartbeat

    @property
    def supervisor(self) -> Supervisor:
        return self.core.supervisor

    @property
    def status(self) -> ControlStatus:
        return self.core.status

    @property
    def request(self) -> DriveRequest | None:
        return self.core.request

    @property
    def ticks(self) -> int:
        return self.core.ticks

    @property
    def driver(self) -> Driver:
        return self.core.driver

    # --- what the HUD reads (carctl.web.car_view.CarView) ----------------------------------

    def telemetry_frame(self) -> TelemetryFrame:
        return self.core.telemetry_frame(self.clock.now(), self.vesc.latest)

    def safety_filters(self) -> Mapping[str, str]:
        return self.status.filters

    def latest_scan(self) -> Scan | None:
        return self.lidar.latest

    def latest_request(self) -> DriveRequest | None:
        return self.core.request

    def hold_deadman(self, client: str, now: float) -> bool:
        return self.core.heartbeat.beat(client, now)

    def release_deadman(self, client: str) -> None:
        self.core.heartbeat.release(client)

    def record_switch(self) -> RunRecorder:
        return self.recorder

    def safety_events(self) -> Sequence[SafetyEvent]:
        return self.core.events

    # --- life cycle --------------------------------------------------------------------------

    async def start(self) -> None:
        if self._started:
            return
        self._started = True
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
        self.brake_now("stopping")
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self.brake_now("stopped")
        # Real time, not the clock: the serial link (and a fake's pty reader) must get the
        # brake frame out before the port closes, stepped clock or not.
        await asyncio.sleep(BRAKE_FLUSH)
        await asyncio.gather(self.lidar.stop(), self.gamepad.stop())
        await self.vesc.close()

    def brake_now(self, reason: str) -> MotorCommand:
        return self.core.brake(reason, self.clock.now(), self.vesc.send)

    # --- the loops ---------------------------------------------------------------------------

    async def _pipeline(self) -> None:
        while True:
            scan = await self.lidar.next_scan()
            self.core.on_scan(scan, self.vesc.latest)

    def _readings(self) -> Readings:
        return Readings(
            now=self.clock.now(),
            scan=self.lidar.latest,
            vesc=self.vesc.latest,
            vesc_connected=self.vesc.connected,
            pad=self.gamepad.latest,
        )

    async def _control(self) -> None:
        next_tick = self.clock.now()
        while True:
            self.core.tick(self._readings(), self.vesc.send)
            next_tick += CONTROL_DT
            delay = next_tick - self.clock.now()
            if delay < -CONTROL_DT:
                next_tick = self.clock.now()  # fell behind: do not burst to catch up
                delay = 0.0
            await self.clock.sleep(delay)
