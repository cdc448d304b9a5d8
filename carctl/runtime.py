"""The car's process: LiDAR → pipeline → request, and a 100 Hz control loop → VESC.

The same code runs on the car and against the simulator's fake devices. The control loop
is the only writer of motor commands and sends one every tick, also when nothing changes,
so the VESC's own timeout stays the last line of defence. Without a dead-man (until the
safety supervisor lands, only the simulator's ``--autodrive`` is one) it brakes.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from dataclasses import dataclass

from carctl.clock import Clock
from carctl.config import Config
from carctl.control import CONTROL_DT, Controller
from carctl.hw.hokuyo import HokuyoClient
from carctl.hw.vesc import VescClient
from carctl.messages import DriveRequest
from carctl.params import ParamStore
from carctl.pipeline.base import Driver, VehicleEstimate
from carctl.pipeline.registry import make_driver
from carctl.telemetry import TelemetryFrame

log = logging.getLogger(__name__)


def driver_limit(request: DriveRequest | None) -> float:
    """The driver's speed limit as the seed logged it ("Maxspeed")."""
    if request is None:
        return 0.0
    return request.speed_limit if math.isfinite(request.speed_limit) else request.speed


SCAN_MAX_AGE = 0.1  # s: an older scan is stale and the car brakes


@dataclass(frozen=True)
class ControlStatus:
    """What the control loop did in its last tick and why (for telemetry and the HUD)."""

    mode: str  # LOCKED or AUTONOMOUS
    reason: str
    speed: float
    steering: float
    sent: bool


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
    ) -> None:
        self.config = config
        self.store = store
        self.clock = clock
        self.autodrive = autodrive
        self.lidar = lidar or HokuyoClient.from_config(config.lidar, clock)
        self.vesc = vesc or VescClient.from_config(config, clock)
        self.controller = Controller(config.car)
        self.driver: Driver = make_driver(store.current.general.driver, config.car)
        self.request: DriveRequest | None = None
        self.status = ControlStatus("LOCKED", "starting", 0.0, 0.0, False)
        self.ticks = 0
        self._tasks: list[asyncio.Task[None]] = []
        self._stopped = False

    async def start(self) -> None:
        await self.lidar.start()
        await self.vesc.start()
        self._tasks = [
            asyncio.create_task(self._pipeline(), name="pipeline"),
            asyncio.create_task(self._control(), name="control loop"),
        ]

    async def stop(self) -> None:
        """Brake first, then stop the loops and the devices; safe to call twice."""
        if self._stopped:
            return
        self._stopped = True
        self.vesc.send(self.controller.brake().command)
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self.vesc.send(self.controller.brake().command)
        await self.lidar.stop()
        await self.vesc.close()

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

    async def _pipeline(self) -> None:
        while True:
            scan = await self.lidar.next_scan()
            params = self.store.current
            if params.general.driver != self.driver.name:
                self.driver = make_driver(params.general.driver, self.config.car)
            est = VehicleEstimate(speed=self.status.speed, steering=self.status.steering)
            try:
                self.request = self.driver.step(scan, params, est)
            except Exception:
                log.exception("driver %s failed on a scan; braking", self.driver.name)
                self.request = None
                self.driver.reset()

    def _decide(self) -> tuple[str, str, DriveRequest | None]:
        if not self.autodrive:
            return "LOCKED", "no dead-man held", None
        scan = self.lidar.latest
        if scan is None:
            return "LOCKED", "no LiDAR scan yet", None
        age = self.clock.now() - scan.stamp
        if age > SCAN_MAX_AGE:
            return "LOCKED", f"LiDAR scan {age * 1000:.0f} ms old", None
        if not self.vesc.connected:
            return "LOCKED", "VESC not connected", None
        req = self.request
        if req is None:
            return "LOCKED", "no drive request", None
        if not (math.isfinite(req.speed) and math.isfinite(req.steering)):
            return "LOCKED", "non-finite drive request", None
        return "AUTONOMOUS", "autodrive", req

    async def _control(self) -> None:
        next_tick = self.clock.now()
        while True:
            mode, reason, req = self._decide()
            mu = self.store.current.general.dynamic_friction
            out = self.controller.tick(req, mu, CONTROL_DT) if req else self.controller.brake()
            sent = self.vesc.send(out.command)
            self.status = ControlStatus(mode, reason, out.speed, out.steering, sent)
            self.ticks += 1
            next_tick += CONTROL_DT
            delay = next_tick - self.clock.now()
            if delay < -CONTROL_DT:
                next_tick = self.clock.now()  # fell behind: do not burst to catch up
                delay = 0.0
            await self.clock.sleep(delay)
