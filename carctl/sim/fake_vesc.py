"""A VESC on a pseudo-terminal: decodes commands, drives a plant, answers like the firmware.

The car's serial client (or any VESC client) opens :attr:`FakeVesc.port` as if it were
``/dev/ttyACM0``. Motor commands go to a :class:`VescPlant` (the simulator's drivetrain or
:class:`SimplePlant`); FW_VERSION and GET_VALUES are answered from the plant and a battery
that sags under load and drains with use; the firmware's command timeout is applied.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import tty
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from carctl.clock import Clock
from carctl.hw import vesc_codec as codec
from carctl.messages import MotorDemand
from carctl.sim.vesc_model import Battery, PlantReadings, VescElectrics
from carctl.tasks import cancel_and_wait

log = logging.getLogger(__name__)


class VescPlant(Protocol):
    """The simulated drivetrain and steering servo behind the fake VESC."""

    def apply(self, demand: MotorDemand) -> None:
        """Called whenever the motor demand changes (command or firmware timeout)."""

    def set_servo(self, position: float) -> None:
        """Servo position 0..1 (the servo holds it until the next one)."""

    def readings(self) -> PlantReadings:
        """The motor's electrical speed and current now."""


class SimplePlant:
    """A stand-in drivetrain: first-order ERPM response, current from acceleration.

    Good enough for tests and ``carctl doctor``; the simulator plugs in its vehicle instead.
    """

    def __init__(
        self,
        clock: Clock,
        *,
        time_constant: float = 0.15,
        amps_per_erpm_per_s: float = 2e-4,
        brake_erpm_per_s_per_amp: float = 2000.0,
        coast_erpm_per_s: float = 1500.0,
        max_erpm: float = 60000.0,
    ) -> None:
        self.max_erpm = max_erpm
        self._clock = clock
        self._tau = time_constant
        self._k_current = amps_per_erpm_per_s
        self._k_brake = brake_erpm_per_s_per_amp
        self._coast = coast_erpm_per_s
        self.demand = MotorDemand("coast")
        self.servo = 0.5
        self._erpm = 0.0
        self._current = 0.0
        self._t = clock.now()

    def apply(self, demand: MotorDemand) -> None:
        self._advance()
        self.demand = demand

    def set_servo(self, position: float) -> None:
        self.servo = position

    def readings(self) -> PlantReadings:
        self._advance()
        return PlantReadings(self._erpm, self._current)

    def _advance(self) -> None:
        now = self._clock.now()
        dt, self._t = max(0.0, now - self._t), now
        if dt == 0.0:
            return
        d = self.demand
        before = self._erpm
        if d.mode == "rpm":
            alpha = min(1.0, dt / self._tau)
            self._erpm += (d.value - self._erpm) * alpha
        elif d.mode == "current":
            self._erpm += d.value / self._k_current * dt
            self._erpm = max(-self.max_erpm, min(self.max_erpm, self._erpm))
        else:
            rate = self._k_brake * d.value if d.mode == "brake" else self._coast
            step = min(abs(self._erpm), rate * dt)
            self._erpm -= step if self._erpm > 0 else -step
        accel = (self._erpm - before) / dt
        self._current = accel * self._k_current
        if d.mode == "brake":
            self._current = -d.value if abs(self._erpm) > 1 else 0.0


@dataclass
class FakeVescStats:
    frames: int = 0
    commands: int = 0
    unknown: int = 0
    timeouts: int = 0
    dropped_writes: int = 0


class FakeVesc:
    """A VESC behind a pty; ``start()`` opens it, ``port`` is the path clients open.

    ``link`` (optional) is a symlink kept pointing at the pty, like the udev rule's
    ``/dev/sensors/vesc``: it lets a client reopen "the same" port after a restart.
    """

    def __init__(
        self,
        plant: VescPlant,
        clock: Clock,
        *,
        firmware: codec.FirmwareVersion | None = None,
        battery: Battery | None = None,
        timeout_msec: int = 1000,
        timeout_brake_current: float = 0.0,
        erpm_per_volt: float = 3200.0,
        link: Path | None = None,
        extra_value_bytes: int = 0,
        tick: float = 0.01,
    ) -> None:
        self.plant = plant
        self._clock = clock
        self.firmware = firmware or codec.FirmwareVersion(5, 3, "FOCBOX", bytes(range(12)))
        self._ids = codec.command_ids(self.firmware)
        self.electrics = VescElectrics(battery or Battery(), erpm_per_volt)
        self.timeout = timeout_msec / 1000.0
        self.timeout_brake_current = timeout_brake_current
        self._link = link
        self._extra = extra_value_bytes
        self._tick = tick
        self.stats = FakeVescStats()
        self.fault = 0
        self.servo: float | None = None
        self.demand = MotorDemand("coast")
        self.timed_out = False
        self._decoder = codec.FrameDecoder()
        self._master: int | None = None
        self._slave: int | None = None
        self._path = ""
        self._task: asyncio.Task[None] | None = None
        self._last_command = 0.0
        self._t = 0.0

    @property
    def battery(self) -> Battery:
        return self.electrics.battery

    @property
    def port(self) -> str:
        """What a client opens: the symlink if one was asked for, else the pty slave."""
        return str(self._link) if self._link is not None else self._path

    @property
    def pty_path(self) -> str:
        return self._path

    async def start(self) -> None:
        if self._master is not None:
            return
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing before a client configures the port
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self._path = os.ttyname(slave)
        if self._link is not None:
            tmp = self._link.with_name(self._link.name + ".tmp")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            tmp.symlink_to(self._path)
            tmp.replace(self._link)
        self._t = self._last_command = self._clock.now()
        asyncio.get_running_loop().add_reader(master, self._on_readable)
        self._task = asyncio.create_task(self._run(), name="fake vesc")

    async def stop(self) -> None:
        """Close the pty (clients see the port vanish); safe to call twice."""
        task, self._task = self._task, None
        await cancel_and_wait(task)
        master, self._master = self._master, None
        slave, self._slave = self._slave, None
        if master is not None:
            asyncio.get_running_loop().remove_reader(master)
            os.close(master)
        if slave is not None:
            os.close(slave)
        if self._link is not None and self._link.is_symlink():
            with contextlib.suppress(OSError):
                if os.readlink(self._link) == self._path:
                    self._link.unlink()

    # --- simulation -----------------------------------------------------------------------

    async def _run(self) -> None:
        while True:
            await self._clock.sleep(self._tick)
            self._update()

    def _update(self) -> codec.Values:
        now = self._clock.now()
        dt, self._t = max(0.0, now - self._t), now
        if not self.timed_out and now - self._last_command > self.timeout:
            self.timed_out = True
            self.stats.timeouts += 1
            if self.timeout_brake_current > 0:
                self._set_demand(MotorDemand("brake", self.timeout_brake_current))
            else:
                self._set_demand(MotorDemand("coast"))
        return self.electrics.update(self.plant.readings(), dt, self.fault)

    def _set_demand(self, demand: MotorDemand) -> None:
        self.demand = demand
        self.plant.apply(demand)

    # --- the serial side ------------------------------------------------------------------

    def _on_readable(self) -> None:
        assert self._master is not None
        try:
            data = os.read(self._master, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return  # no client has the port open right now
        for payload in self._decoder.feed(data):
            self.stats.frames += 1
            self._on_command(payload)

    def _motor_command(self, demand: MotorDemand) -> None:
        self._last_command = self._clock.now()
        self.timed_out = False
        self._set_demand(demand)

    def _on_command(self, payload: bytes) -> None:
        cmd = codec.decode_command(payload, self._ids)
        if cmd is None:
            self.stats.unknown += 1
            return
        self.stats.commands += 1
        name = cmd.name
        if name == "fw_version":
            self._write(codec.encode_fw_version(self.firmware))
        elif name == "get_values":
            values = self._update()
            payload_out = codec.encode_values(values, self.firmware, self._ids.get_values)
            self._write(payload_out + bytes(self._extra))
        elif name == "alive":
            self._last_command = self._clock.now()
            self.timed_out = False
        elif name == "set_rpm":
            self._motor_command(MotorDemand("rpm", cmd.value))
        elif name == "set_current":
            self._motor_command(MotorDemand("current", cmd.value))
        elif name == "set_current_brake":
            self._motor_command(MotorDemand("brake", abs(cmd.value)))
        elif name == "set_servo_pos":
            self.servo = min(1.0, max(0.0, cmd.value))
            self.plant.set_servo(self.servo)
        else:
            self.stats.unknown += 1

    def _write(self, payload: bytes) -> None:
        if self._master is None:
            return
        try:
            os.write(self._master, codec.encode_frame(payload))
        except OSError:
            self.stats.dropped_writes += 1
