"""Hokuyo UST-10LX client: SCIP 2.0 over TCP, publishing each scan as a :class:`Scan`.

On every connection it stops a stream left running (QT), reads the sensor's own geometry
and range limits (PP) instead of trusting constants, switches the laser on (BM) and
streams (MD). A lost link is retried with exponential backoff until :meth:`stop`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections import deque
from dataclasses import dataclass

import numpy as np

from carctl.clock import Clock
from carctl.config import LidarConfig
from carctl.hw.latest import Latest
from carctl.hw.scip import (
    ParserStats,
    Reply,
    ScipParser,
    ScipProtocolError,
    SensorParams,
    TimestampUnwrapper,
    VersionInfo,
    decode_scan,
    encode_command,
    md_command,
    status_error,
)
from carctl.messages import Scan
from carctl.tasks import cancel_and_wait

log = logging.getLogger(__name__)


@dataclass
class HokuyoStats:
    """Link health for the HUD and ``carctl doctor``."""

    connects: int = 0
    disconnects: int = 0
    scans: int = 0
    corrupt_steps: int = 0
    bad_scans: int = 0


class HokuyoClient:
    """Streams scans from a SCIP 2.0 sensor at ``host:port`` into :attr:`scans`.

    Host stamps come from ``clock`` when a scan's last byte arrives; sensor stamps are the
    sensor's 24-bit millisecond counter, unwrapped, in seconds. Network waits (connect,
    replies, scan silence) are in real time because the sensor is real.
    """

    def __init__(
        self,
        host: str,
        port: int,
        clock: Clock,
        *,
        cluster: int = 1,
        connect_timeout: float = 2.0,
        reply_timeout: float = 1.0,
        scan_timeout: float = 0.5,
        backoff_initial: float = 0.1,
        backoff_max: float = 5.0,
    ) -> None:
        self.host = host
        self.port = port
        self._clock = clock
        self._cluster = cluster
        self._connect_timeout = connect_timeout
        self._reply_timeout = reply_timeout
        self._scan_timeout = scan_timeout
        self._backoff_initial = backoff_initial
        self._backoff_max = backoff_max
        self.scans: Latest[Scan] = Latest()
        self.version: VersionInfo | None = None
        self.params: SensorParams | None = None
        self.connected = False
        self.last_error = ""
        self.stats = HokuyoStats()
        self._parser = ScipParser()
        self._pending: deque[Reply] = deque()
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._task: asyncio.Task[None] | None = None
        self._unwrapper = TimestampUnwrapper()
        self._session_scans = 0

    @classmethod
    def from_config(cls, config: LidarConfig, clock: Clock) -> HokuyoClient:
        return cls(
            config.host,
            config.port,
            clock,
            scan_timeout=config.scan_timeout,
            backoff_max=config.reconnect_max,
        )

    @property
    def parser_stats(self) -> ParserStats:
        return self._parser.stats

    @property
    def latest(self) -> Scan | None:
        return self.scans.value

    async def next_scan(self) -> Scan:
        """The next scan to arrive (bound the wait with ``asyncio.timeout``)."""
        return await self.scans.next()

    async def start(self) -> None:
        if self._task is None:
            self._task = asyncio.create_task(self._run(), name=f"hokuyo {self.host}:{self.port}")

    async def stop(self) -> None:
        """Stop streaming (QT), close the link and the reconnect loop; safe to repeat."""
        task, self._task = self._task, None
        await cancel_and_wait(task)
        if self._writer is not None and self._reader is not None:
            with contextlib.suppress(Exception):
                async with asyncio.timeout(0.3):
                    await self._command(encode_command("QT"))
        await self._close()

    async def _run(self) -> None:
        delay = self._backoff_initial
        while True:
            self._session_scans = 0
            try:
                await self._session()
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # any failure of the link is a reason to reconnect
                error = f"{type(exc).__name__}: {exc}"
                if error != self.last_error:  # one line per new problem, not per retry
                    log.warning("LiDAR tcp://%s:%d: %s", self.host, self.port, error)
                self.last_error = error
            await self._close()
            if self._session_scans:
                delay = self._backoff_initial
            await self._clock.sleep(delay)
            delay = min(delay * 2.0, self._backoff_max)

    async def _session(self) -> None:
        # asyncio.timeout, not wait_for: on Python 3.11 wait_for loses a cancellation that
        # races with the read finishing, and stop() would then wait forever.
        async with asyncio.timeout(self._connect_timeout):
            self._reader, self._writer = await asyncio.open_connection(self.host, self.port)
        self._parser.reset()
        self._pending.clear()
        self._unwrapper.reset()
        await self._command(encode_command("QT"))
        self.version = VersionInfo.from_reply(await self._command(encode_command("VV")))
        params = SensorParams.from_reply(await self._command(encode_command("PP")))
        self.params = params
        (await self._command(encode_command("BM"))).raise_for_status(b"00", b"02")
        md = md_command(params.amin, params.amax, self._cluster)
        (await self._command(md)).raise_for_status()
        self.connected = True
        self.stats.connects += 1
        while True:
            while self._pending:
                self._on_reply(self._pending.popleft(), params)
            await self._read(self._scan_timeout)

    async def _read(self, within: float) -> None:
        assert self._reader is not None
        async with asyncio.timeout(within):
            data = await self._reader.read(65536)
        if not data:
            raise ConnectionError("connection closed by the sensor")
        self._pending.extend(self._parser.feed(data))

    async def _command(self, request: bytes) -> Reply:
        """Send one request and return its reply, skipping scans still in flight."""
        assert self._writer is not None
        echo = request.rstrip(b"\n")
        self._writer.write(request)
        await self._writer.drain()
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self._reply_timeout
        while True:
            while self._pending:
                reply = self._pending.popleft()
                if reply.echo == echo and reply.status != b"99":
                    return reply
            remaining = deadline - loop.time()
            if remaining <= 0:
                raise TimeoutError(f"no reply to {echo.decode('ascii', 'replace')}")
            await self._read(remaining)

    def _on_reply(self, reply: Reply, params: SensorParams) -> None:
        if reply.status != b"99" or reply.timestamp is None:
            if not reply.ok:
                raise status_error(reply.command, reply.status)
            return
        try:
            data = decode_scan(reply)
        except (ScipProtocolError, ValueError):
            self.stats.bad_scans += 1
            return
        mm = data.ranges_mm.astype(np.float64)
        ranges = mm / 1000.0
        ranges[(mm < params.dmin) | (mm > params.dmax)] = np.inf
        ranges[data.corrupt] = np.nan
        self.stats.corrupt_steps += int(data.corrupt.sum())
        centre = data.start + (data.cluster - 1) / 2.0
        scan = Scan(
            ranges=ranges,
            angle_min=params.step_angle(centre),
            angle_increment=params.angle_resolution * data.cluster,
            stamp=self._clock.now(),
            range_min=params.dmin / 1000.0,
            range_max=params.dmax / 1000.0,
            sensor_stamp=self._unwrapper.unwrap(data.timestamp) / 1000.0,
        )
        self.stats.scans += 1
        self._session_scans += 1
        self.scans.publish(scan)

    async def _close(self) -> None:
        if self.connected:
            self.stats.disconnects += 1
        self.connected = False
        writer, self._writer, self._reader = self._writer, None, None
        if writer is not None:
            writer.close()
            with contextlib.suppress(Exception):
                async with asyncio.timeout(0.5):
                    await writer.wait_closed()
