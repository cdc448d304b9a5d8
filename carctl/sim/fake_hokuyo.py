"""A UST-10LX on 127.0.0.1: a SCIP 2.0 TCP server serving the simulator's scans at 40 Hz.

It speaks the protocol the way the sensor does (echoes, statuses, checksums, MD/ME streams
with counts and intervals, time adjustment), so any correct SCIP client can drive the
simulated car, not only carctl's. Clients may come and go; one that vanishes mid-stream is
forgotten without disturbing the others.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from carctl.clock import Clock
from carctl.hw.scip import (
    SCAN_COMMANDS,
    TIMESTAMP_MODULUS,
    Request,
    encode_key_value_line,
    encode_reply,
    encode_scan_reply,
    encode_value,
    parse_request,
    with_checksum,
)

log = logging.getLogger(__name__)

ScanProvider = Callable[[], npt.NDArray[np.float64]]
"""Returns one revolution: ranges in metres for steps AMIN..AMAX (1081 for the UST-10LX),
``inf`` (or anything beyond DMAX) for no echo, ``nan`` for a failed measurement."""

_MAX_BACKLOG = 256 * 1024
_MAX_COMMAND = 1024
_NO_ECHO_MM = 0
_ERROR_MM = 1


@dataclass(frozen=True)
class SensorSpec:
    """What the fake reports in VV and PP (UST-10LX values by default)."""

    model: str = "UST-10LX"
    dmin: int = 20
    dmax: int = 30000
    ares: int = 1440
    amin: int = 0
    amax: int = 1080
    afrt: int = 540
    scan_rpm: int = 2400
    vendor: str = "Hokuyo Automatic Co., Ltd."
    product: str = "SOKUIKI Sensor UST-10LX (carctl simulator)"
    firmware: str = "carctl-fake 1.0"
    serial: str = "H0000001"

    @property
    def steps(self) -> int:
        return self.amax - self.amin + 1

    @property
    def scan_period(self) -> float:
        return 60.0 / self.scan_rpm


@dataclass
class _Stream:
    request: Request
    start: int
    end: int
    cluster: int
    interval: int
    remaining: int
    endless: bool
    intensity: bool
    skip: int = 0


@dataclass(eq=False)
class _Session:
    writer: asyncio.StreamWriter
    stream: _Stream | None = None
    time_adjust: bool = False
    closed: bool = False


@dataclass
class FakeHokuyoStats:
    clients: int = 0
    scans_sent: int = 0
    commands: int = 0
    bad_commands: int = 0
    dropped_clients: int = 0
    provider_errors: int = 0


class FakeHokuyo:
    """SCIP 2.0 server; ``start()`` binds (``port=0`` picks a free one), ``stop()`` ends it."""

    def __init__(
        self,
        provider: ScanProvider,
        clock: Clock,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        spec: SensorSpec | None = None,
        start_time_ms: int = 0,
    ) -> None:
        self._provider = provider
        self._clock = clock
        self._host = host
        self._requested_port = port
        self.spec = spec or SensorSpec()
        self.stats = FakeHokuyoStats()
        self._server: asyncio.Server | None = None
        self._ticker: asyncio.Task[None] | None = None
        self._sessions: set[_Session] = set()
        self._handlers: set[asyncio.Task[None]] = set()
        self._laser_on = False
        self._t0 = 0.0
        self._start_time_ms = start_time_ms
        self._port = 0

    @property
    def host(self) -> str:
        return self._host

    @property
    def port(self) -> int:
        """The bound TCP port (valid after :meth:`start`)."""
        return self._port

    @property
    def url(self) -> str:
        return f"tcp://{self._host}:{self._port}"

    @property
    def client_count(self) -> int:
        return len(self._sessions)

    async def start(self) -> None:
        if self._server is not None:
            return
        self._t0 = self._clock.now()
        self._server = await asyncio.start_server(
            self._on_client, self._host, self._requested_port, reuse_address=True
        )
        self._port = int(self._server.sockets[0].getsockname()[1])
        self._ticker = asyncio.create_task(self._tick_loop(), name="fake hokuyo scans")

    async def stop(self) -> None:
        """Close the listening socket and every client; safe to call twice."""
        server, self._server = self._server, None
        ticker, self._ticker = self._ticker, None
        if ticker is not None:
            ticker.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await ticker
        if server is not None:
            server.close()
        for session in list(self._sessions):
            self._drop(session)
        # Closed transports end the handlers by EOF; cancelling them would make asyncio's
        # start_server callback log the cancellation as an error.
        handlers = list(self._handlers)
        if handlers:
            _, pending = await asyncio.wait(handlers, timeout=1.0)
            for task in pending:
                task.cancel()
        if server is not None:
            with contextlib.suppress(Exception):
                async with asyncio.timeout(1.0):
                    await server.wait_closed()

    # --- time and scans -------------------------------------------------------------------

    def sensor_time_ms(self, at: float | None = None) -> int:
        """The sensor's millisecond clock at clock time ``at`` (now when None)."""
        now = self._clock.now() if at is None else at
        elapsed = int((now - self._t0) * 1000.0)
        return (self._start_time_ms + elapsed) % TIMESTAMP_MODULUS

    def _scan_mm(self) -> npt.NDArray[np.int64] | None:
        """One revolution from the provider, as the sensor's millimetre codes."""
        try:
            metres = np.asarray(self._provider(), dtype=np.float64)
        except Exception:  # a broken provider must not take the server down
            log.exception("scan provider failed")
            self.stats.provider_errors += 1
            return None
        steps = self.spec.steps
        if metres.shape != (steps,):
            log.error("scan provider returned shape %s, expected (%d,)", metres.shape, steps)
            self.stats.provider_errors += 1
            return None
        with np.errstate(invalid="ignore"):
            mm = np.round(np.where(np.isfinite(metres), metres, 0.0) * 1000.0)
        codes: npt.NDArray[np.int64] = np.clip(mm, 0, (1 << 18) - 1).astype(np.int64)
        codes[np.isposinf(metres)] = _NO_ECHO_MM
        codes[np.isnan(metres) | np.isneginf(metres)] = _ERROR_MM
        return codes

    def _clustered(
        self, mm: npt.NDArray[np.int64], start: int, end: int, cluster: int
    ) -> npt.NDArray[np.int64]:
        part = mm[start - self.spec.amin : end - self.spec.amin + 1]
        if cluster <= 1:
            return part
        groups = -(-part.size // cluster)
        padded = np.full(groups * cluster, np.inf)
        valid = part >= self.spec.dmin
        padded[: part.size] = np.where(valid, part, np.inf)
        nearest = padded.reshape(groups, cluster).min(axis=1)
        return np.where(np.isfinite(nearest), nearest, _NO_ECHO_MM).astype(np.int64)

    def _scan_reply(
        self, echo: bytes, status: bytes, mm: npt.NDArray[np.int64], stream: _Stream, stamp: int
    ) -> bytes:
        values = self._clustered(mm, stream.start, stream.end, stream.cluster)
        width = SCAN_COMMANDS[stream.request.command]
        intensities = None
        if stream.intensity:
            intensities = np.where(values >= self.spec.dmin, 2000, 0)
        elif width == 2:
            values = np.minimum(values, (1 << 12) - 1)
        return encode_scan_reply(echo, status, stamp, values, intensities, min(width, 3))

    async def _tick_loop(self) -> None:
        period = self.spec.scan_period
        deadline = self._clock.now()
        while True:
            deadline += period
            await self._clock.sleep(deadline - self._clock.now())
            if self._clock.now() - deadline > period / 2:
                # Late (a stalled host): this scan goes now and the cadence restarts from
                # here. Catching up would send scans back to back, which no spinning sensor
                # does and which naive clients (one reply per read) merge into one.
                deadline = self._clock.now()
            streaming = [s for s in self._sessions if s.stream is not None and not s.closed]
            if not streaming:
                continue
            mm = self._scan_mm()
            if mm is None:
                continue
            # Stamped with the time the scan was due, as a spinning sensor's clock stamps
            # its revolutions on a fixed cadence, however late the host sends them.
            stamp = self.sensor_time_ms(deadline)
            for session in streaming:
                self._send_stream_scan(session, mm, stamp)

    def _send_stream_scan(self, session: _Session, mm: npt.NDArray[np.int64], stamp: int) -> None:
        stream = session.stream
        assert stream is not None
        if stream.skip > 0:
            stream.skip -= 1
            return
        stream.skip = stream.interval
        if not stream.endless:
            stream.remaining -= 1
        req = stream.request
        count = 0 if stream.endless else stream.remaining
        echo = Request(req.command, req.params[:11] + b"%02d" % count, req.tag).echo
        self._write(session, self._scan_reply(echo, b"99", mm, stream, stamp))
        self.stats.scans_sent += 1
        if not stream.endless and stream.remaining <= 0:
            session.stream = None

    # --- clients --------------------------------------------------------------------------

    async def _on_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._handlers.add(task)
        session = _Session(writer)
        self._sessions.add(session)
        self.stats.clients += 1
        buf = bytearray()
        skipping = False  # inside an over-long line, which is ignored up to its LF
        try:
            while not session.closed:
                chunk = await reader.read(4096)
                if not chunk:
                    break
                buf += chunk
                while (nl := buf.find(b"\n")) >= 0:
                    line = bytes(buf[:nl]).rstrip(b"\r")
                    del buf[: nl + 1]
                    if skipping:
                        skipping = False
                        self.stats.bad_commands += 1
                    else:
                        self._on_line(session, line)
                if len(buf) > _MAX_COMMAND:
                    buf.clear()
                    skipping = True
        except ConnectionError:
            self.stats.dropped_clients += 1
        finally:
            self._drop(session)
            if task is not None:
                self._handlers.discard(task)

    def _drop(self, session: _Session) -> None:
        session.closed = True
        session.stream = None
        self._sessions.discard(session)
        session.writer.close()

    def _write(self, session: _Session, data: bytes) -> None:
        transport = session.writer.transport
        if session.closed or transport.is_closing():
            self._drop(session)
            return
        if transport.get_write_buffer_size() > _MAX_BACKLOG:
            log.warning("dropping a SCIP client that stopped reading")
            self.stats.dropped_clients += 1
            self._drop(session)
            return
        session.writer.write(data)

    def _reply(
        self, session: _Session, echo: bytes, status: bytes, lines: list[bytes] | None = None
    ) -> None:
        self._write(session, encode_reply(echo, status, lines or ()))

    def _state_code(self, session: _Session) -> int:
        if session.time_adjust:
            return 2
        if any(s.stream is not None for s in self._sessions):
            return 4
        return 0

    def _on_line(self, session: _Session, line: bytes) -> None:
        if not line:
            return
        self.stats.commands += 1
        req = parse_request(line)
        if req is None:
            self.stats.bad_commands += 1
            self._reply(session, line, b"0E")
            return
        handler = self._handlers_by_command.get(req.command)
        if handler is None:
            self.stats.bad_commands += 1
            self._reply(session, req.echo, b"0E")
            return
        handler(self, session, req)

    def _cmd_vv(self, session: _Session, req: Request) -> None:
        s = self.spec
        lines = [
            encode_key_value_line("VEND", s.vendor),
            encode_key_value_line("PROD", s.product),
            encode_key_value_line("FIRM", s.firmware),
            encode_key_value_line("PROT", "SCIP 2.0"),
            encode_key_value_line("SERI", s.serial),
        ]
        self._reply(session, req.echo, b"00", lines)

    def _cmd_pp(self, session: _Session, req: Request) -> None:
        s = self.spec
        items = [
            ("MODL", s.model),
            ("DMIN", str(s.dmin)),
            ("DMAX", str(s.dmax)),
            ("ARES", str(s.ares)),
            ("AMIN", str(s.amin)),
            ("AMAX", str(s.amax)),
            ("AFRT", str(s.afrt)),
            ("SCAN", str(s.scan_rpm)),
        ]
        self._reply(session, req.echo, b"00", [encode_key_value_line(k, v) for k, v in items])

    def _cmd_ii(self, session: _Session, req: Request) -> None:
        measuring = session.stream is not None
        items = [
            ("MODL", self.spec.model),
            ("LASR", "ON" if self._laser_on else "OFF"),
            ("SCSP", str(self.spec.scan_rpm)),
            ("MESM", "Measuring by MD" if measuring else "Idle"),
            ("SBPS", "Ethernet 100 [Mbps]"),
            ("TIME", f"{self.sensor_time_ms():06X}"),
            ("STAT", "Stable 000 no error."),
        ]
        self._reply(session, req.echo, b"00", [encode_key_value_line(k, v) for k, v in items])

    def _cmd_bm(self, session: _Session, req: Request) -> None:
        if session.time_adjust:
            self._reply(session, req.echo, b"10")
            return
        status = b"02" if self._laser_on else b"00"
        self._laser_on = True
        self._reply(session, req.echo, status)

    def _cmd_qt(self, session: _Session, req: Request) -> None:
        session.stream = None
        if not any(s.stream is not None for s in self._sessions):
            self._laser_on = False
        self._reply(session, req.echo, b"00")

    def _cmd_rs(self, session: _Session, req: Request) -> None:
        session.stream = None
        session.time_adjust = False
        self._laser_on = False
        self._reply(session, req.echo, b"00")

    def _cmd_tm(self, session: _Session, req: Request) -> None:
        if req.params == b"0":
            session.stream = None
            session.time_adjust = True
            self._reply(session, req.echo, b"00")
        elif req.params == b"1":
            if not session.time_adjust:
                self._reply(session, req.echo, b"01")
                return
            line = with_checksum(encode_value(self.sensor_time_ms(), 4))
            self._reply(session, req.echo, b"00", [line])
        elif req.params == b"2":
            session.time_adjust = False
            self._reply(session, req.echo, b"00")
        else:
            self._reply(session, req.echo, b"01")

    def _cmd_st(self, session: _Session, req: Request) -> None:
        code = self._state_code(session)
        self._reply(session, req.echo, b"00", [with_checksum(b"%03d" % code)])

    def _parse_range(self, req: Request, length: int) -> tuple[bytes, int, int, int]:
        """Status (``00`` or the sensor's error code), start, end and cluster of a request."""
        p = req.params
        if len(p) < 4 or not p[:4].isdigit():
            return b"01", 0, 0, 0
        if len(p) < 8 or not p[4:8].isdigit():
            return b"02", 0, 0, 0
        if len(p) < 10 or not p[8:10].isdigit():
            return b"03", 0, 0, 0
        if len(p) != length or not p.isdigit():
            return b"06", 0, 0, 0
        start, end, cluster = int(p[0:4]), int(p[4:8]), int(p[8:10])
        if not self.spec.amin <= start <= self.spec.amax:
            return b"01", 0, 0, 0
        if end > self.spec.amax:
            return b"04", 0, 0, 0
        if end < start:
            return b"05", 0, 0, 0
        return b"00", start, end, max(cluster, 1)

    def _cmd_md(self, session: _Session, req: Request) -> None:
        status, start, end, cluster = self._parse_range(req, 13)
        if status != b"00":
            self._reply(session, req.echo, status)
            return
        if session.time_adjust:
            self._reply(session, req.echo, b"10")
            return
        interval, count = int(req.params[10:11]), int(req.params[11:13])
        width = SCAN_COMMANDS[req.command]
        self._laser_on = True
        session.stream = _Stream(
            req, start, end, cluster, interval, count, count == 0, intensity=width == 6
        )
        self._reply(session, req.echo, b"00")

    def _cmd_gd(self, session: _Session, req: Request) -> None:
        status, start, end, cluster = self._parse_range(req, 10)
        if status != b"00":
            self._reply(session, req.echo, status)
            return
        if not self._laser_on or session.time_adjust:
            self._reply(session, req.echo, b"10")
            return
        mm = self._scan_mm()
        if mm is None:
            self._reply(session, req.echo, b"50")
            return
        stream = _Stream(req, start, end, cluster, 0, 1, False, SCAN_COMMANDS[req.command] == 6)
        self._write(session, self._scan_reply(req.echo, b"00", mm, stream, self.sensor_time_ms()))

    _handlers_by_command: ClassVar[dict[bytes, Callable[[FakeHokuyo, _Session, Request], None]]] = {
        b"VV": _cmd_vv,
        b"PP": _cmd_pp,
        b"II": _cmd_ii,
        b"BM": _cmd_bm,
        b"QT": _cmd_qt,
        b"RS": _cmd_rs,
        b"RT": _cmd_rs,
        b"TM": _cmd_tm,
        b"%ST": _cmd_st,
        b"MD": _cmd_md,
        b"ME": _cmd_md,
        b"MS": _cmd_md,
        b"GD": _cmd_gd,
        b"GE": _cmd_gd,
        b"GS": _cmd_gd,
    }
