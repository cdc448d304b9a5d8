"""Two carctl processes racing each other through the real protocols: one
``carctl sim --devices-only --cars 2`` serves both cars (a fake Hokuyo on 127.0.0.1 and a
fake VESC pty each, every car's body in the other's LiDAR), and two ``carctl sim
--drive-only`` processes drive them, ours with the racing layer behind a slower car."""

from __future__ import annotations

import asyncio
import contextlib
import json
import re
import signal
import sys
from pathlib import Path
from typing import IO

import pytest

pytestmark = pytest.mark.realtime

ADDRESS = re.compile(r"^(car\d) (LiDAR|VESC): (\S+)$")
RACE_TIMEOUT = 300.0  # one lap behind a slower car takes ~30 s; a loaded machine stalls it


async def _carctl(*args: str, log: IO[bytes] | None = None) -> asyncio.subprocess.Process:
    """``carctl sim ARGS``; its output piped, or both streams into ``log``."""
    pipe = asyncio.subprocess.PIPE
    return await asyncio.create_subprocess_exec(
        sys.executable, "-m", "carctl", "sim", *args,
        stdout=log or pipe, stderr=log or pipe,
    )  # fmt: skip


async def _addresses(server: asyncio.subprocess.Process, cars: int) -> dict[str, dict[str, str]]:
    """The LiDAR URL and VESC pty of each car, as the server prints them on stderr (its
    stdout carries the JSON result)."""
    assert server.stderr is not None
    found: dict[str, dict[str, str]] = {}
    while sum(len(v) for v in found.values()) < 2 * cars:
        line = await server.stderr.readline()
        if not line:
            raise AssertionError("the device server ended before printing its addresses")
        m = ADDRESS.match(line.decode().strip())
        if m:
            found.setdefault(m[1], {})[m[2]] = m[3]
    return found


async def _stop(proc: asyncio.subprocess.Process) -> None:
    if proc.returncode is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGINT)
        try:
            await asyncio.wait_for(proc.communicate(), 30.0)
        except TimeoutError:
            proc.kill()
            await proc.wait()


@pytest.mark.timeout(RACE_TIMEOUT + 60)
async def test_two_processes_race_a_lap_without_contact(tmp_path: Path) -> None:
    server = await _carctl(
        "--devices-only", "--cars", "2", "--laps", "1", "--track", "seed", "--seed", "3",
        "--start-gap", "6", "--json",
    )  # fmt: skip
    drivers: list[asyncio.subprocess.Process] = []
    try:
        where = await asyncio.wait_for(_addresses(server, 2), 60.0)
        settings = {
            "car1": ["--set", "racing.enabled=true"],  # ours, behind
            "car2": ["--set", "max_speed=4"],  # the slower car ahead, no racing layer
        }
        for name, extra in settings.items():
            port = where[name]["LiDAR"].rsplit(":", 1)[1]
            log = (tmp_path / f"{name}.log").open("wb")
            drivers.append(
                await _carctl(
                    "--drive-only",
                    "--autodrive",
                    "--lidar-port",
                    port,
                    "--vesc-port",
                    where[name]["VESC"],
                    *extra,
                    log=log,
                )
            )
            log.close()  # the child holds its own copy
        # The server ends itself when car1 has driven its lap (or crashed).
        out, _ = await asyncio.wait_for(server.communicate(), RACE_TIMEOUT)
    finally:
        for proc in [*drivers, server]:
            await _stop(proc)
    result = json.loads(out.decode().strip().splitlines()[-1])
    totals = result["field"]["totals"]
    assert result["completed"] >= 1 and result["crashes"] == 0, result["crash"]
    assert totals["contacts"] == 0, result["field"]["contacts"]
    cars = {car["name"]: car for car in result["field"]["cars"]}
    assert cars["car2"]["crash"] is None
    assert cars["car2"]["distance_m"] > 50.0  # the other process drove its car too
    assert totals["min_gap_m"] > 0.0
