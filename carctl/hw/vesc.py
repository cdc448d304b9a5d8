"""VESC/FOCBOX serial client: motor and servo commands out, polled state in.

It reads FW_VERSION first and picks command ids and the GET_VALUES layout by it, polls
GET_VALUES at ``poll_rate`` into :attr:`VescClient.state`, and reopens the port when it
vanishes (unplugged USB, closed pty) and comes back. The control loop calls :meth:`send`.
"""

from __future__ import annotations

import asyncio
import logging
from dataclasses import dataclass
from typing import Any

import serial_asyncio_fast

from carctl.clock import Clock
from carctl.config import CarConfig, Config
from carctl.hw import vesc_codec as codec
from carctl.hw.latest import Latest
from carctl.messages import MotorCommand
from carctl.tasks import cancel_and_wait

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class VescState:
    """One GET_VALUES reply in SI units, with the clock time it arrived."""

    erpm: float
    speed: float
    v_in: float
    motor_current: float
    input_current: float
    duty: float
    temp_fet: float
    temp_motor: float
    tachometer: int
    tachometer_abs: int
    amp_hours: float
    watt_hours: float
    fault: int
    stamp: float

    @property
    def fault_name(self) -> str:
        return codec.fault_name(self.fault)

    @classmethod
    def from_values(cls, v: codec.Values, car: CarConfig, stamp: float) -> VescState:
        """A decoded GET_VALUES reply in SI units (the client's and the fast simulator's)."""
        return cls(
            erpm=v.erpm,
            speed=car.erpm_to_speed(v.erpm),
            v_in=v.v_in,
            motor_current=v.motor_current,
            input_current=v.input_current,
            duty=v.duty,
            temp_fet=v.temp_fet,
            temp_motor=v.temp_motor,
            tachometer=v.tachometer,
            tachometer_abs=v.tachometer_abs,
            amp_hours=v.amp_hours,
            watt_hours=v.watt_hours,
            fault=v.fault,
            stamp=stamp,
        )


@dataclass
class VescStats:
    connects: int = 0
    disconnects: int = 0
    states: int = 0
    bad_replies: int = 0
    commands_sent: int = 0
    commands_dropped: int = 0


class _Link(asyncio.Protocol):
    """Bytes from the port into the frame decoder; loss into a future."""

    def __init__(self, client: VescClient) -> None:
        self.client = client
        self.decoder = codec.FrameDecoder()
        self.transport: asyncio.Transport | None = None
        self.lost: asyncio.Future[None] = asyncio.get_running_loop().create_future()

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport

    def data_received(self, data: bytes) -> None:
        for payload in self.decoder.feed(data):
            self.client._on_payload(payload)

    def connection_lost(self, exc: Exception | None) -> None:
        if not self.lost.done():
            self.lost.set_result(None)


class VescClient:
    """Talks to one VESC on ``port``; speeds come from ``car``'s ERPM gain."""

    def __init__(
        self,
        port: str,
        clock: Clock,
        car: CarConfig,
        *,
        baudrate: int = 115200,
        poll_rate: float = 50.0,
        reply_timeout: float = 0.5,
        backoff_initial: float = 0.05,
        backoff_max: float = 2.0,
    ) -> None:
        self.port = port
        self._clock = clock
        self._car = car
        self._baudrate = baudrate
        self._poll_period = 1.0 / poll_rate
        self._reply_timeout = reply_timeout
        self._backoff_initial = backoff_initial
        self._backoff_max = backoff_max
        self.state: Latest[VescState] = Latest()
        self.firmware: codec.FirmwareVersion | None = None
        self.connected = False
        self.last_error = ""
        self.stats = VescStats()
        self._ids: codec.CommandIds | None = None
        self._link: _Link | None = None
        self._task: asyncio.Task[None] | None = None
        self._fw_future: asyncio.Future[codec.FirmwareVersion] | None = None
        self._last_state_at = 0.0

    @classmethod
    def from_config(cls, config: Config, clock: Clock) -> VescClient:
        v = config.vesc
        return cls(
            v.port,
            clock,
            config.car,
            baudrate=v.baudrate,
            poll_rate=v.poll_rate,
            reply_timeout=v.reply_timeout,
            backoff_max=v.reconnect_max,
        )

    @property
    def latest(self) -> VescState | None:
        return self.state.value

    @property
    def decoder_stats(self) -> codec.DecoderStats | None:
        return self._link.decoder.stats if self._link else None

    async def start(self) -> None:
        if self._task is None:
            self._task = asyncio.create_task(self._run(), name=f"vesc {self.port}")

    async def close(self) -> None:
        """Stop polling and close the port; safe to call twice."""
        task, self._task = self._task, None
        await cancel_and_wait(task)
        self._drop_link()

    def send(self, command: MotorCommand) -> bool:
        """Write one control tick (motor, then servo) at once; ``False`` if not connected."""
        ids = self._ids
        link = self._link
        if not self.connected or ids is None or link is None or link.transport is None:
            self.stats.commands_dropped += 1
            return False
        if command.erpm is not None:
            motor = codec.set_rpm(command.erpm, ids)
        else:
            motor = codec.set_current_brake(command.brake_current or 0.0, ids)
        servo = codec.set_servo_pos(command.servo, ids)
        link.transport.write(codec.encode_frame(motor) + codec.encode_frame(servo))
        self.stats.commands_sent += 1
        return True

    def send_alive(self) -> bool:
        """Reset the firmware's command timeout without changing the motor demand."""
        link = self._link
        if not self.connected or self._ids is None or link is None or link.transport is None:
            return False
        link.transport.write(codec.encode_frame(codec.alive(self._ids)))
        return True

    async def _run(self) -> None:
        delay = self._backoff_initial
        while True:
            states_before = self.stats.states
            try:
                await self._session()
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # every failure of the port means: reopen it later
                error = f"{type(exc).__name__}: {exc}"
                if error != self.last_error:  # one line per new problem, not per retry
                    log.warning("VESC %s: %s", self.port, error)
                self.last_error = error
            self._drop_link()
            if self.stats.states > states_before:
                delay = self._backoff_initial
            await self._clock.sleep(delay)
            delay = min(delay * 2.0, self._backoff_max)

    async def _open(self) -> _Link:
        loop = asyncio.get_running_loop()
        kwargs: dict[str, Any] = {"url": self.port, "baudrate": self._baudrate}
        transport, protocol = await serial_asyncio_fast.create_serial_connection(
            loop, lambda: _Link(self), **kwargs
        )
        assert isinstance(protocol, _Link)
        protocol.transport = transport  # connection_made only runs on a later loop pass
        return protocol

    async def _session(self) -> None:
        """One open port: firmware first, then polling until the port is lost."""
        link = await self._open()
        self._link = link
        fw = await self._read_firmware(link)
        self.firmware = fw
        self._ids = codec.command_ids(fw)
        self.connected = True
        self.stats.connects += 1
        self._last_state_at = self._clock.now()
        while not link.lost.done():
            assert link.transport is not None
            link.transport.write(codec.encode_frame(codec.get_values(self._ids)))
            await self._clock.sleep(self._poll_period)
            if self._clock.now() - self._last_state_at > self._reply_timeout:
                raise TimeoutError(f"no GET_VALUES reply for {self._reply_timeout} s")
        raise ConnectionError(f"port {self.port} lost")

    async def _read_firmware(self, link: _Link) -> codec.FirmwareVersion:
        for _ in range(3):
            self._fw_future = asyncio.get_running_loop().create_future()
            assert link.transport is not None
            link.transport.write(codec.encode_frame(codec.fw_version()))
            try:
                async with asyncio.timeout(self._reply_timeout):
                    return await self._fw_future
            except TimeoutError:
                if link.lost.done():
                    break
        raise TimeoutError("no FW_VERSION reply")

    def _on_payload(self, payload: bytes) -> None:
        cid = payload[0]
        if cid == 0:
            try:
                fw = codec.decode_fw_version(payload)
            except ValueError:
                self.stats.bad_replies += 1
                return
            if self._fw_future is not None and not self._fw_future.done():
                self._fw_future.set_result(fw)
            return
        if self._ids is None or self.firmware is None or cid != self._ids.get_values:
            return  # replies to requests we never made (or before the firmware is known)
        try:
            v = codec.decode_values(payload, self.firmware)
        except (ValueError, codec.UnsupportedFirmware):
            self.stats.bad_replies += 1
            return
        now = self._clock.now()
        self._last_state_at = now
        self.stats.states += 1
        self.state.publish(VescState.from_values(v, self._car, now))

    def _drop_link(self) -> None:
        if self.connected:
            self.stats.disconnects += 1
        self.connected = False
        self._ids = None
        link, self._link = self._link, None
        if link is not None and link.transport is not None:
            link.transport.close()
