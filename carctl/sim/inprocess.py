"""The simulated car's devices without sockets: fast mode's LiDAR and VESC.

The real-time modes put the car's own Hokuyo and VESC clients in front of fake devices on
TCP and a pty. Fast mode steps the world as fast as the CPU allows, so its devices are
in-process — but they report what the clients would: scans stamped when they were taken,
and VESC states from the same electrical model as the fake VESC (battery sag, duty,
tachometer), polled at the client's rate. The car's core cannot tell the difference, so
its supervisor watches the same ages, voltages and speeds it watches on the car.
"""

from __future__ import annotations

from carctl.hw.vesc import VescState
from carctl.messages import MotorCommand, Scan
from carctl.sim.devices import VehiclePlant
from carctl.sim.vesc_model import Battery, VescElectrics
from carctl.sim.world import World


class InProcessVesc:
    """Commands go straight to the vehicle; states come at ``[vesc] poll_rate``."""

    def __init__(self, world: World, battery: Battery | None = None) -> None:
        self.world = world
        self.plant = VehiclePlant(world)
        self.electrics = VescElectrics(battery or Battery())
        self.period = 1.0 / world.config.vesc.poll_rate
        self.connected = True
        self.latest: VescState | None = None
        self.commands = 0
        self._polled = world.time
        self._next = world.time

    def send(self, command: MotorCommand) -> bool:
        self.world.command(command)
        self.commands += 1
        return True

    def poll(self) -> VescState | None:
        """The newest state at the world's time (a new one every poll period)."""
        now = self.world.time
        if now + 1e-9 >= self._next:
            values = self.electrics.update(self.plant.readings(), now - self._polled)
            self._polled = now
            self._next += self.period
            if self._next <= now:
                self._next = now + self.period
            self.latest = VescState.from_values(values, self.world.config.car, now)
        return self.latest


class InProcessLidar:
    """The newest scan the world cast, as the Hokuyo client would hold it."""

    def __init__(self, world: World) -> None:
        self.world = world
        self.latest: Scan | None = None
        self.scans = 0

    def take(self) -> Scan:
        scan = self.world.scan()
        self.latest = scan
        self.scans += 1
        return scan
