"""The Hokuyo client against the fake UST-10LX and against scripted raw servers."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Awaitable, Callable

import numpy as np
import pytest

from carctl.clock import MonotonicClock
from carctl.hw import scip
from carctl.hw.hokuyo import HokuyoClient
from carctl.messages import Scan
from carctl.sim.fake_hokuyo import FakeHokuyo, SensorSpec
from tests.ticks import eventually

pytestmark = pytest.mark.realtime  # the clients and the fake sensor on the wall clock
HOST = "127.0.0.1"


def ranges_for(spec: SensorSpec) -> np.ndarray:
    r = np.linspace(0.5, 8.0, spec.steps)
    r[10] = np.inf  # no echo
    r[11] = 0.005  # below DMIN
    r[12] = 45.0  # beyond DMAX
    return r


@pytest.fixture
async def fake() -> AsyncIterator[FakeHokuyo]:
    server = FakeHokuyo(lambda: ranges_for(SensorSpec()), MonotonicClock())
    await server.start()
    yield server
    await server.stop()


def client_for(port: int, **kw: float) -> HokuyoClient:
    return HokuyoClient(HOST, port, MonotonicClock(), backoff_initial=0.02, backoff_max=0.1, **kw)


async def next_scan(client: HokuyoClient, within: float = 1.0) -> Scan:
    async with asyncio.timeout(within):
        return await client.next_scan()


async def test_scans_arrive_in_metres_with_stamps(fake: FakeHokuyo) -> None:
    client = client_for(fake.port)
    await client.start()
    try:
        first = await next_scan(client)
        second = await next_scan(client)
    finally:
        await client.stop()
    expected = ranges_for(SensorSpec())
    assert first.ranges.shape == (1081,)
    assert np.isinf(first.ranges[10:13]).all()
    keep = np.isfinite(first.ranges)
    assert np.allclose(first.ranges[keep], np.round(expected[keep], 3))
    assert first.angle_min == pytest.approx(-math.radians(135))
    assert first.angle_max == pytest.approx(math.radians(135))
    assert first.range_min == pytest.approx(0.02) and first.range_max == pytest.approx(30.0)
    assert second.stamp > first.stamp
    assert first.sensor_stamp is not None and second.sensor_stamp is not None
    # In seconds, a scan period apart: the fake stamps a scan with the time it was due, as
    # a spinning sensor does, so a host that sends the first one late (0.022 s between the
    # stamps of send time seen once) does not bring the next one's stamp closer. Only a
    # scan later than half a period restarts the cadence, and then the gap is longer.
    assert 0.025 - 0.002 <= second.sensor_stamp - first.sensor_stamp < 0.5
    assert client.version is not None and "UST-10LX" in client.version.product


async def test_geometry_and_limits_come_from_pp() -> None:
    spec = SensorSpec(amin=44, amax=725, afrt=384, ares=1024, dmin=60, dmax=5600, scan_rpm=600)
    server = FakeHokuyo(lambda: np.full(spec.steps, 1.0), MonotonicClock(), spec=spec)
    await server.start()
    client = client_for(server.port)
    await client.start()
    try:
        scan = await next_scan(client)
    finally:
        await client.stop()
        await server.stop()
    assert scan.ranges.shape == (spec.steps,)
    assert scan.angle_min == pytest.approx((44 - 384) * 2 * math.pi / 1024)
    assert scan.angle_increment == pytest.approx(2 * math.pi / 1024)
    assert scan.range_max == pytest.approx(5.6)


async def test_stop_sends_qt_and_is_idempotent(fake: FakeHokuyo) -> None:
    client = client_for(fake.port)
    await client.start()
    await next_scan(client)
    assert fake._laser_on
    await client.stop()
    await client.stop()
    assert not fake._laser_on
    assert not client.connected
    await eventually(lambda: fake.client_count == 0)  # the fake saw the hang-up


async def test_reconnects_after_server_restart() -> None:
    clock = MonotonicClock()
    server = FakeHokuyo(lambda: np.full(1081, 2.0), clock)
    await server.start()
    port = server.port
    client = client_for(port, scan_timeout=0.2)
    await client.start()
    try:
        await next_scan(client)
        await server.stop()
        await eventually(lambda: not client.connected)  # within its 0.2 s scan timeout
        server = FakeHokuyo(lambda: np.full(1081, 3.0), clock, port=port)
        await server.start()
        scan = await next_scan(client, 2.0)
        assert scan.ranges[0] == pytest.approx(3.0)
        assert client.stats.connects == 2
        assert client.stats.disconnects >= 1
    finally:
        await client.stop()
        await server.stop()


Script = Callable[[asyncio.StreamReader, asyncio.StreamWriter], Awaitable[None]]


async def raw_server(script: Script) -> tuple[asyncio.Server, int]:
    server = await asyncio.start_server(script, HOST, 0)
    return server, int(server.sockets[0].getsockname()[1])


def pp_reply() -> bytes:
    items = [
        ("MODL", "UST-10LX"),
        ("DMIN", "20"),
        ("DMAX", "30000"),
        ("ARES", "1440"),
        ("AMIN", "0"),
        ("AMAX", "1080"),
        ("AFRT", "540"),
        ("SCAN", "2400"),
    ]
    lines = [scip.encode_key_value_line(k, v) for k, v in items]
    return scip.encode_reply(b"PP", b"00", lines)


async def answer_setup(
    reader: asyncio.StreamReader, send: Callable[[bytes], Awaitable[None]], count: int = 5
) -> None:
    """Answer QT, VV, PP, BM and MD like a sensor."""
    for _ in range(count):
        line = (await reader.readline()).rstrip(b"\n")
        if line == b"PP":
            await send(pp_reply())
        elif line == b"VV":
            await send(scip.encode_reply(b"VV", b"00", [scip.encode_key_value_line("VEND", "x")]))
        elif line == b"BM":
            await send(scip.encode_reply(b"BM", b"02"))
        else:
            await send(scip.encode_reply(line, b"00"))


async def test_partial_reads_and_corrupt_lines() -> None:
    """Replies dribbled in 7-byte pieces, a scan still in flight before the QT reply, and a
    corrupt data line: the scan comes through with exactly its steps marked NaN."""
    values = np.full(1081, 1500)
    good = scip.encode_scan_reply(b"MD0000108001000", b"99", 10, values)
    bad = bytearray(scip.encode_scan_reply(b"MD0000108001000", b"99", 35, values))
    lines = bytes(bad).split(b"\n")
    offset = sum(len(x) + 1 for x in lines[:3]) + 66 * 2 + 3
    bad[offset] ^= 0x02

    async def script(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        async def send(data: bytes) -> None:
            for i in range(0, len(data), 7):
                writer.write(data[i : i + 7])
                await writer.drain()

        await reader.readline()  # QT: a scan still in flight arrives before its reply
        await send(good + scip.encode_reply(b"QT", b"00"))
        await answer_setup(reader, send, 4)
        await send(bytes(bad))
        await corrupt_seen.wait()  # the client only sees scans published after it asks
        await send(good)
        await reader.read()  # hold the link until the client leaves

    corrupt_seen = asyncio.Event()
    server, port = await raw_server(script)
    client = client_for(port)
    await client.start()
    try:
        corrupt_scan = await next_scan(client, 2.0)
        corrupt_seen.set()  # next_scan below asks before the script runs again
        clean_scan = await next_scan(client, 2.0)
    finally:
        await client.stop()
        server.close()
    nan_steps = np.flatnonzero(np.isnan(corrupt_scan.ranges))
    assert nan_steps.tolist() == list(range(128 // 3, 191 // 3 + 1))
    assert np.allclose(np.delete(corrupt_scan.ranges, nan_steps), 1.5)
    assert not np.isnan(clean_scan.ranges).any()
    assert client.parser_stats.corrupt_data_lines == 1
    assert client.stats.corrupt_steps == len(nan_steps)


async def test_refused_md_is_retried_with_backoff() -> None:
    attempts = 0

    async def script(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        nonlocal attempts
        attempts += 1

        async def send(data: bytes) -> None:
            writer.write(data)
            await writer.drain()

        for _ in range(4):
            line = (await reader.readline()).rstrip(b"\n")
            if line == b"PP":
                await send(pp_reply())
            else:
                await send(scip.encode_reply(line, b"00", ()))
        line = (await reader.readline()).rstrip(b"\n")
        await send(scip.encode_reply(line, b"50"))  # hardware fault
        await reader.read()

    server, port = await raw_server(script)
    client = client_for(port)
    await client.start()
    try:
        await eventually(lambda: attempts >= 2 and "HardwareFaultError" in client.last_error)
    finally:
        await client.stop()
        server.close()
    assert client.stats.scans == 0


async def test_timestamp_wrap_keeps_sensor_time_monotonic() -> None:
    # Wrap 0.4 s after start: the first scan comes before it even on a loaded machine,
    # and 30 scans (0.75 s) cross it.
    start = scip.TIMESTAMP_MODULUS - 400
    server = FakeHokuyo(lambda: np.full(1081, 1.0), MonotonicClock(), start_time_ms=start)
    await server.start()
    client = client_for(server.port)
    await client.start()
    try:
        stamps = [(await next_scan(client)).sensor_stamp for _ in range(30)]
    finally:
        await client.stop()
        await server.stop()
    assert all(s is not None for s in stamps)
    floats = [s for s in stamps if s is not None]
    assert floats == sorted(floats)
    assert floats[-1] > scip.TIMESTAMP_MODULUS / 1000.0


# --- the fake sensor on its own -----------------------------------------------------------


class RawClient:
    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader, self.writer = reader, writer
        self.parser = scip.ScipParser()
        self.pending: list[scip.Reply] = []

    @classmethod
    async def connect(cls, port: int) -> RawClient:
        return cls(*await asyncio.open_connection(HOST, port))

    async def reply(self) -> scip.Reply:
        async with asyncio.timeout(1.0):
            while not self.pending:
                data = await self.reader.read(65536)
                if not data:
                    raise ConnectionError("closed by the fake")
                self.pending += self.parser.feed(data)
        return self.pending.pop(0)

    async def ask(self, line: bytes) -> scip.Reply:
        self.writer.write(line + b"\n")
        return await self.reply()

    def close(self) -> None:
        self.writer.close()


async def test_fake_answers_like_a_ust(fake: FakeHokuyo) -> None:
    c = await RawClient.connect(fake.port)
    vv = await c.ask(b"VV")
    assert scip.VersionInfo.from_reply(vv).protocol == "SCIP 2.0"
    pp = scip.SensorParams.from_reply(await c.ask(b"PP"))
    assert (pp.amin, pp.amax, pp.afrt, pp.ares, pp.scan_rpm) == (0, 1080, 540, 1440, 2400)
    assert scip.key_values(await c.ask(b"II"))["LASR"] == "OFF"
    gd_off = await c.ask(b"GD0000108001")
    assert gd_off.status == b"10"
    assert (await c.ask(b"BM")).status == b"00"
    assert (await c.ask(b"BM")).status == b"02"
    gd = await c.ask(b"GD0000108001")
    assert gd.status == b"00"
    assert scip.decode_scan(gd).ranges_mm[0] == 500
    ge = scip.decode_scan(await c.ask(b"GE0010010002"))
    assert ge.intensities is not None and ge.ranges_mm.shape == (46,)
    assert (await c.ask(b"TM1")).status != b"00"
    assert (await c.ask(b"TM0")).status == b"00"
    assert scip.parse_sensor_state(await c.ask(b"%ST")) == 2
    t1 = scip.parse_time(await c.ask(b"TM1"))
    assert 0 <= t1 < 10_000
    assert (await c.ask(b"TM2")).status == b"00"
    assert (await c.ask(b"XX")).status == b"0E"
    assert (await c.ask(b"MD0000999901000")).status == b"04"
    tagged = await c.ask(b"QT;tag1")
    assert tagged.echo == b"QT;tag1" and tagged.status == b"00"
    assert (await c.ask(b"RS")).status == b"00"
    c.close()


async def test_fake_md_count_and_me(fake: FakeHokuyo) -> None:
    c = await RawClient.connect(fake.port)
    assert (await c.ask(b"MD0000108001003")).status == b"00"
    echoes = [(await c.reply()).echo for _ in range(3)]
    assert echoes == [b"MD0000108001002", b"MD0000108001001", b"MD0000108001000"]
    assert scip.parse_sensor_state(await c.ask(b"%ST")) == 0
    assert (await c.ask(b"ME0000108001000")).status == b"00"
    scan = scip.decode_scan(await c.reply())
    assert scan.intensities is not None and scan.ranges_mm.shape == (1081,)
    assert scip.parse_sensor_state(await c.ask(b"%ST")) == 4
    qt = await c.ask(b"QT")
    while qt.status == b"99":  # scans already in flight
        qt = await c.reply()
    assert qt.echo == b"QT"
    c.close()


async def test_client_vanishing_mid_stream_does_not_hurt_the_server(fake: FakeHokuyo) -> None:
    for _ in range(3):
        c = await RawClient.connect(fake.port)
        await c.ask(b"MD0000108001000")
        await c.reply()
        c.writer.transport.abort()
    await eventually(lambda: fake.client_count == 0)
    client = client_for(fake.port)
    await client.start()
    try:
        assert (await next_scan(client)).ranges.shape == (1081,)
    finally:
        await client.stop()
    assert fake.stats.clients == 4


async def test_fake_survives_garbage_commands(fake: FakeHokuyo) -> None:
    c = await RawClient.connect(fake.port)
    c.writer.write(b"\x00\xff\xfe garbage\n" + b"Q" * 70_000 + b"\n")
    assert (await c.ask(b"PP")).status == b"00"
    assert fake.stats.bad_commands >= 1
    c.close()
