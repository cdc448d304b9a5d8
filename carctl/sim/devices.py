"""The simulated car as the outside world sees it: its LiDAR and its VESC.

The world runs in real time in a task of its own; the fake Hokuyo serves its scans over
TCP and the fake VESC drives its motor and servo from a pty. Whatever talks to these two —
carctl's own drivers or any other stack — drives the simulated car as it would the real
one.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from pathlib import Path

from carctl.clock import Clock
from carctl.messages import MotorDemand
from carctl.sim.fake_hokuyo import FakeHokuyo
from carctl.sim.fake_vesc import FakeVesc
from carctl.sim.field import Field
from carctl.sim.laptimer import LapEvent
from carctl.sim.vesc_model import PlantReadings
from carctl.sim.world import World
from carctl.tasks import cancel_and_wait

log = logging.getLogger(__name__)

PHYSICS_PERIOD = 0.005  # s between world advances in real time
MAX_CATCH_UP = 0.05  # s: after a longer stall the world skips ahead instead of jumping
VESC_TIMEOUT_MS = 200  # the VESC app setting the README recommends
VESC_TIMEOUT_BRAKE_A = 10.0


class VehiclePlant:
    """The fake VESC's motor and servo are the simulated vehicle's."""

    def __init__(self, world: World) -> None:
        self.world = world

    def apply(self, demand: MotorDemand) -> None:
        self.world.vehicle.set_drive(demand)

    def set_servo(self, position: float) -> None:
        self.world.vehicle.set_servo(position)

    def readings(self) -> PlantReadings:
        s = self.world.state
        cfg = self.world.config
        # The wheel speed the VESC reads, with the configured odometry scale error.
        erpm = s.vx * self.world.plant.speed_to_erpm_gain * cfg.sim.odometry_scale
        # Motor current from the force it delivers (same amperes-to-force as braking).
        current = s.ax / cfg.sim.brake_decel_per_amp if abs(s.vx) > 0.05 else 0.0
        return PlantReadings(erpm=erpm, motor_current=current)


class WorldClock:
    """The simulated world's time, for everything that runs against the simulated car.

    The world advances in real time, but a stalled host (a busy laptop, a loaded CI
    machine) pauses it instead of letting it jump: measured on this clock, the car's
    software sees no stall either, so a scheduling hiccup of the host never looks like a
    stale sensor. Sleeping is real time, since the world runs in real time.
    """

    def __init__(self, world: World) -> None:
        self._world = world

    def now(self) -> float:
        return self._world.time

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds))


class SimulatedCar:
    """World + fake LiDAR + fake VESC. The world is paced by the real ``clock``; the fake
    devices run on the world's own time (:class:`WorldClock`, see :attr:`device_clock`)."""

    def __init__(
        self,
        world: World,
        clock: Clock,
        *,
        lidar_port: int = 0,
        vesc_link: Path | None = None,
        on_step: Callable[[list[LapEvent]], None] | None = None,
    ) -> None:
        self.world = world
        self.clock = clock
        self.device_clock = WorldClock(world)
        self.lidar = FakeHokuyo(world.scan_ranges, self.device_clock, port=lidar_port)
        self.vesc = FakeVesc(
            VehiclePlant(world),
            self.device_clock,
            timeout_msec=VESC_TIMEOUT_MS,
            timeout_brake_current=VESC_TIMEOUT_BRAKE_A,
            link=vesc_link,
        )
        self._on_step = on_step
        self._task: asyncio.Task[None] | None = None
        # Whether this car advances its own world (a field of cars advances them together).
        self.own_physics = True

    @property
    def lidar_url(self) -> str:
        return self.lidar.url

    @property
    def vesc_port(self) -> str:
        return self.vesc.port

    async def start(self) -> None:
        if self._task is not None:
            return
        await self.lidar.start()
        await self.vesc.start()
        if self.own_physics:
            self._task = asyncio.create_task(self._physics(), name="sim physics")

    async def stop(self) -> None:
        """Stop the world and close both devices; safe to call twice."""
        task, self._task = self._task, None
        await cancel_and_wait(task)
        await self.lidar.stop()
        await self.vesc.stop()

    async def _physics(self) -> None:
        def step(dt: float) -> None:
            events = self.world.advance(dt)
            if self._on_step is not None:
                self._on_step(events)

        await paced(self.clock, step)


async def paced(clock: Clock, step: Callable[[float], None]) -> None:
    """Call ``step(dt)`` every ``PHYSICS_PERIOD`` of ``clock`` with the time elapsed, at
    most ``MAX_CATCH_UP`` (a stalled host pauses the world instead of jumping it)."""
    last = clock.now()
    while True:
        await clock.sleep(PHYSICS_PERIOD)
        now = clock.now()
        dt, last = now - last, now
        if dt > MAX_CATCH_UP:
            # Harmless (the car's software runs on this world's clock), so only a long
            # stall is worth a warning.
            level = logging.WARNING if dt > 0.5 else logging.DEBUG
            log.log(level, "host stalled the simulation for %.3f s; it pauses", dt)
            dt = MAX_CATCH_UP
        step(dt)


class SimulatedField:
    """Several simulated cars on one track in real time, each with its own fake LiDAR
    (``lidar_port + k`` when a port is given) and fake VESC; one task advances them all
    (:class:`~carctl.sim.field.Field`), so each car's LiDAR sees the others."""

    def __init__(
        self,
        field: Field,
        clock: Clock,
        *,
        lidar_port: int = 0,
        on_step: Callable[[list[list[LapEvent]]], None] | None = None,
    ) -> None:
        self.field = field
        self.clock = clock
        self.cars = [
            SimulatedCar(w, clock, lidar_port=lidar_port + k if lidar_port else 0)
            for k, w in enumerate(field.worlds)
        ]
        for car in self.cars:
            car.own_physics = False
        self._on_step = on_step
        self._task: asyncio.Task[None] | None = None

    async def start(self) -> None:
        if self._task is not None:
            return
        try:
            for car in self.cars:
                await car.start()
        except BaseException:
            await self.stop()
            raise
        self._task = asyncio.create_task(paced(self.clock, self._step), name="sim field")

    def _step(self, dt: float) -> None:
        events = self.field.advance(dt)
        if self._on_step is not None:
            self._on_step(events)

    async def stop(self) -> None:
        """Stop the world and close every car's devices; safe to call twice."""
        task, self._task = self._task, None
        await cancel_and_wait(task)
        for car in self.cars:
            await car.stop()
