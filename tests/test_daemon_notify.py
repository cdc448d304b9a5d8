"""sd_notify and the service watchdog: READY after the devices, WATCHDOG only while the
control loop ticks, STOPPING on the way out — against a fake NOTIFY_SOCKET."""

from __future__ import annotations

import asyncio
import io
import logging
import os
from pathlib import Path

import pytest

from carctl.daemon.notify import Notifier
from carctl.params import ParamStore
from carctl.runtime.loops import Runtime
from carctl.stack.car import CarRun, run_car
from tests.notify_server import NotifyServer
from tests.safety_rig import Rig


class Withheld(logging.Handler):
    """Counts the monitor's "withholding the watchdog ping" records as they are logged."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.count = 0
        self._logged = asyncio.Event()

    def emit(self, record: logging.LogRecord) -> None:
        if "withholding the watchdog ping" in record.getMessage():
            self.count += 1
            self._logged.set()

    async def at_least(self, n: int, within: float = 5.0) -> None:
        async with asyncio.timeout(within):
            while self.count < n:
                self._logged.clear()
                await self._logged.wait()


def test_without_notify_socket_nothing_is_sent() -> None:
    notifier = Notifier.from_env({})
    assert not notifier.enabled and notifier.watchdog_interval is None
    assert notifier.notify(READY=1) is False
    notifier.close()
    notifier.close()  # twice is harmless


@pytest.mark.parametrize("kind", ["path", "abstract"])
def test_datagrams_reach_plain_and_abstract_sockets(kind: str, tmp_path: Path) -> None:
    server = NotifyServer.at(tmp_path) if kind == "path" else NotifyServer.abstract()
    try:
        notifier = Notifier.from_env({"NOTIFY_SOCKET": server.address, "WATCHDOG_USEC": "3000000"})
        assert notifier.watchdog_interval == pytest.approx(1.5)
        assert notifier.notify(READY=1, STATUS="AUTONOMOUS (rb)\nsecond line")
        assert notifier.notify(WATCHDOG=1)
        server.drain()
        assert server.snapshot() == [
            {"READY": "1", "STATUS": "AUTONOMOUS (rb) second line"},
            {"WATCHDOG": "1"},
        ]
        notifier.close()
    finally:
        server.close()


def test_a_missing_socket_is_counted_not_raised(tmp_path: Path) -> None:
    notifier = Notifier(str(tmp_path / "gone"))
    assert notifier.notify(READY=1) is False and notifier.notify(READY=1) is False
    assert notifier.dropped == 2 and notifier.sent == 0


def test_watchdog_pid_of_another_process_means_no_pings() -> None:
    env = {"NOTIFY_SOCKET": "@x", "WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"}
    assert Notifier.from_env(env).watchdog_interval is None
    env["WATCHDOG_PID"] = str(os.getpid())
    assert Notifier.from_env(env).watchdog_interval == pytest.approx(1.0)


@pytest.mark.realtime
async def test_run_car_is_ready_after_its_devices_pings_while_ticking_and_says_stopping(
    tmp_path: Path,
) -> None:
    server = NotifyServer.abstract()
    notifier = Notifier(server.address, watchdog_usec=200_000)  # a ping every 0.1 s
    rig = Rig(tmp_path)
    await rig.car.start()
    try:
        config = rig.runtime_config()
        stop = asyncio.Event()
        ready: asyncio.Future[Runtime] = asyncio.get_running_loop().create_future()
        task = asyncio.create_task(
            run_car(
                config,
                ParamStore(),
                CarRun(
                    gamepad=rig.gamepad(config),
                    stop=stop,
                    on_ready=ready,
                    out=io.StringIO(),
                    notifier=notifier,
                ),
            )
        )
        runtime = await ready
        await server.until(lambda: server.first("READY") is not None)
        # READY came once both devices answered, and says so.
        assert runtime.lidar.latest is not None and runtime.vesc.latest is not None
        status = server.first("READY")
        assert status is not None and "LiDAR ok, VESC ok" in status["STATUS"]
        assert status["STATUS"].startswith("LOCKED")
        await server.until(lambda: server.count("WATCHDOG") >= 5)

        # The control loop dies while the event loop runs on: the pings must stop.
        control = next(t for t in asyncio.all_tasks() if t.get_name() == "control loop")
        withheld = Withheld()
        logging.getLogger("carctl.daemon.monitor").addHandler(withheld)
        try:
            before = server.count("WATCHDOG")
            control.cancel()
            await withheld.at_least(5)  # five ping periods: the monitor said so five times
        finally:
            logging.getLogger("carctl.daemon.monitor").removeHandler(withheld)
        server.drain()
        # At most the one check right after the last tick may still pass.
        assert server.count("WATCHDOG") - before <= 1

        stop.set()
        assert await task == 0
        server.drain()
        last = server.snapshot()[-1]
        assert last["STOPPING"] == "1" and "braking" in last["STATUS"]
        assert rig.car.vesc.demand.mode == "brake"  # and the brake went out before that
    finally:
        await rig.car.stop()
        server.close()
