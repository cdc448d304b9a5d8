"""The fake UST-10LX must serve any correct SCIP 2.0 client, not only carctl's: here the
independent ``hokuyolx`` package (written against real UST/UTM LX sensors) talks to it."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Iterator

import hokuyolx
import numpy as np
import pytest

from carctl.clock import MonotonicClock
from carctl.sim.fake_hokuyo import FakeHokuyo

pytestmark = pytest.mark.realtime  # the fake streams at the sensor's 40 Hz


@pytest.fixture
def fake_port() -> Iterator[int]:
    """A fake sensor on 127.0.0.1 in a thread of its own (hokuyolx is a blocking client)."""
    ports: list[int] = []
    started, stop = threading.Event(), threading.Event()
    ranges = np.full(1081, 2.5)
    ranges[540] = 1.234

    def serve() -> None:
        async def main() -> None:
            server = FakeHokuyo(lambda: ranges, MonotonicClock())
            await server.start()
            ports.append(server.port)
            started.set()
            await asyncio.to_thread(stop.wait)
            await server.stop()

        asyncio.run(main())

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    assert started.wait(5.0), "fake sensor did not start"
    yield ports[0]
    stop.set()
    thread.join(timeout=5.0)


def test_hokuyolx_single_scan_and_stream(fake_port: int) -> None:
    laser = hokuyolx.HokuyoLX(addr=("127.0.0.1", fake_port))
    try:
        _, scan = laser.get_dist()
        assert scan.shape == (1081,)
        assert scan[540] == 1234 and scan[0] == 2500
        # hokuyolx reads 512 bytes at a time until the buffer ends in LF LF, so a client
        # that falls a scan behind (a loaded CI machine) reads two scans as one: it trips
        # over the empty line between them or keeps only one — on a real UST-10LX as on
        # the fake. Every 4th scan (MD's scan interval 3: 100 ms apart) makes that rare,
        # not impossible (one of 25 runs with both cores busy kept 4 of 5). What the fake
        # owes: each scan hokuyolx reads is right, and the stream counts down to its end.
        streamed = [item for item in laser.iter_dist(5, skips=3)]
        remaining = [int(item[2]) for item in streamed]
        assert remaining[-1] == 0 and remaining == sorted(set(remaining), reverse=True)
        assert len(streamed) >= 3 and all(0 <= r < 5 for r in remaining)
        for item in streamed:
            arrays = [x for x in item if isinstance(x, np.ndarray)]
            assert arrays and arrays[0][540] == 1234
    finally:
        laser.close()
