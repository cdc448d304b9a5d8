"""Issue 20: the control loop under a HUD flood, measured where the car's commands arrive.

Three processes plus the floods, so nothing measured shares a loop with what loads it:

* the instrument: the simulated car behind its fake Hokuyo (TCP) and fake VESC (pty),
  logging every motor command the VESC receives with the time it arrived
  (CLOCK_MONOTONIC, the same clock in every process). It stands in for the car's hardware,
  which does not share the Jetson's CPU, so it runs at ``nice -5`` when allowed (root);
* ``carctl run`` on those fakes at 100 Hz control, HUD on 127.0.0.1, as on the car;
* this process: a legitimate HUD client (token; counts telemetry, holds the dead-man for
  1 s every 2 s and times each release until the first brake command);
* the floods, each in a process of its own (``tests/hud_flood_clients.py``);
* a bare ticker: a process doing nothing but the same 100 Hz schedule, at the same
  priority as ``carctl run``. It shares the CPU with everything but no loop with anyone,
  so its gaps in a phase are what the machine (2 cores shared with the floods and with
  whatever else runs) costs any process; ``carctl run``'s gaps beyond those are the HUD's.
  The CPU time ``carctl run`` spends in each phase (``/proc``) says the same in seconds,
  and its event loop thread's ``schedstat`` splits the time into running (the loop's
  work, the HUD's included) and waiting in the kernel's run queue for a CPU (the
  machine's share, which no code in the process can change).

Phases of ``--seconds`` each, a 2 s pause between them: quiet; (a) 2 websocket ping floods
and 2 schema GET floods, no token; (b) a token holder asking for 20 reports at once of a
30-minute telemetry CSV, again as soon as all 20 are answered; (c) 200 idle and 200
slow-header connections, re-opened whenever the server closes one. For each: the VESC
command rate against the quiet one, the p99 and largest gap between commands, the
legitimate client's telemetry rate, whether its holds drove and how its releases braked.

``.venv/bin/python bench/hud_flood.py [--seconds 10] [--json]``
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import aiohttp
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from report_speed import write_run  # noqa: E402

from carctl.clock import MonotonicClock  # noqa: E402
from carctl.config import Config  # noqa: E402
from carctl.messages import MotorDemand  # noqa: E402
from carctl.sim.devices import SimulatedCar  # noqa: E402
from carctl.sim.fake_vesc import FakeVesc, PlantReadings, VescPlant  # noqa: E402
from carctl.sim.track import load_track  # noqa: E402
from carctl.sim.world import World  # noqa: E402

TOKEN = "bench-flood-token-0123456789"
HOLD_S, PAUSE_S, BEAT_S = 1.0, 1.0, 0.05
SETTLE_S = 2.0
DRIVING = ("rpm", "current")


# --- the instrument ---------------------------------------------------------------------


class CommandLog:
    """The fake VESC's plant, noting each motor command's arrival (not the firmware's own
    timeout, which also sets a demand)."""

    def __init__(self, inner: VescPlant, vesc: FakeVesc) -> None:
        self.inner, self.vesc = inner, vesc
        self.times: list[float] = []
        self.modes: list[str] = []

    def apply(self, demand: MotorDemand) -> None:
        if not self.vesc.timed_out:
            self.times.append(time.monotonic())
            self.modes.append(demand.mode)
        self.inner.apply(demand)

    def set_servo(self, position: float) -> None:
        self.inner.set_servo(position)

    def readings(self) -> PlantReadings:
        return self.inner.readings()


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process, from /proc (Linux)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def loop_thread_times(pid: int) -> tuple[float, float]:
    """(s on a CPU, s waiting for one) of the process's main thread: its event loop."""
    run_ns, wait_ns, _ = Path(f"/proc/{pid}/schedstat").read_text().split()
    return int(run_ns) / 1e9, int(wait_ns) / 1e9


async def devices() -> dict[str, Any]:
    with contextlib.suppress(PermissionError):
        os.setpriority(os.PRIO_PROCESS, 0, -5)
    world = World(load_track("seed"), Config(), seed=0)
    car = SimulatedCar(world, MonotonicClock())
    log = CommandLog(car.vesc.plant, car.vesc)
    car.vesc.plant = log
    await car.start()
    print(f"LiDAR: {car.lidar_url}", flush=True)
    print(f"VESC: {car.vesc_port}", flush=True)
    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    await stop.wait()
    await car.stop()
    return {"t": log.times, "mode": log.modes, "timeouts": car.vesc.stats.timeouts}


# --- the legitimate client ----------------------------------------------------------------


@dataclass
class Legit:
    """A HUD user during the flood: watches telemetry and holds to drive now and then."""

    base: str
    telemetry: list[tuple[float, str]] = field(default_factory=list)  # (time, DriveMode)
    holds: list[tuple[float, float]] = field(default_factory=list)  # (pressed, released)
    refused: list[str] = field(default_factory=list)

    async def run(self, stop: asyncio.Event, ready: asyncio.Event) -> None:
        async with (
            aiohttp.ClientSession() as http,
            http.ws_connect(self.base + "/ws", headers={"Origin": self.base}) as ws,
        ):
            await ws.send_json({"type": "auth", "token": TOKEN})
            reader = asyncio.create_task(self._read(ws, ready))
            try:
                await ready.wait()
                while not stop.is_set():
                    await self._hold(ws)
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(stop.wait(), PAUSE_S)
            finally:
                reader.cancel()

    async def _read(self, ws: aiohttp.ClientWebSocketResponse, ready: asyncio.Event) -> None:
        async for msg in ws:
            data = json.loads(msg.data)
            if data["type"] == "telemetry":
                row = data["row"]
                self.telemetry.append((time.monotonic(), str(row.get("DriveMode"))))
                if str(row.get("Safety", "")).startswith("ready"):
                    ready.set()
            elif data["type"] == "refused":
                self.refused.append(str(data.get("reason")))

    async def _hold(self, ws: aiohttp.ClientWebSocketResponse) -> None:
        pressed = time.monotonic()
        while time.monotonic() - pressed < HOLD_S:
            await ws.send_json({"type": "deadman", "held": True})
            await asyncio.sleep(BEAT_S)
        await ws.send_json({"type": "deadman", "held": False})
        self.holds.append((pressed, time.monotonic()))


# --- the run ---------------------------------------------------------------------------------


def _line(proc: subprocess.Popen[str], prefix: str, timeout: float = 30.0) -> str:
    assert proc.stdout is not None
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            break
        if line.startswith(prefix):
            return line.removeprefix(prefix).strip()
    raise RuntimeError(f"no line starting with {prefix!r}")


def _flood(kind: str, base: str, seconds: float, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "tests.hud_flood_clients", kind, base, "--seconds", str(seconds),
         *extra],
        cwd=ROOT, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip


def phases(base: str, seconds: float, report_path: str) -> list[tuple[str, list[Any]]]:
    def unauthenticated() -> list[subprocess.Popen[str]]:
        return [_flood("ws-ping", base, seconds) for _ in range(2)] + [
            _flood("get", base, seconds, "--path", "/api/params/schema") for _ in range(2)
        ]

    def reports() -> list[subprocess.Popen[str]]:
        args = ("--path", report_path, "--token", TOKEN, "--count", "20")
        return [_flood("reports", base, seconds, *args)]

    def connections() -> list[subprocess.Popen[str]]:
        return [
            _flood("idle", base, seconds, "--count", "200"),
            _flood("slow-header", base, seconds, "--count", "200"),
        ]

    return [
        ("quiet", []),
        ("(a) no token: 2 ws ping + 2 schema GET floods", [unauthenticated]),
        ("(b) token: 20 reports at once of a 30-min CSV", [reports]),
        ("(c) 200 idle + 200 slow-header connections", [connections]),
    ]


@dataclass(frozen=True)
class Usage:
    """What ``carctl run`` used of the machine in a window (seconds)."""

    cpu: float  # all its threads
    loop_run: float  # the event loop thread on a CPU
    loop_wait: float  # the event loop thread runnable but waiting for a CPU

    @classmethod
    def of(cls, pid: int) -> Usage:
        return cls(cpu_seconds(pid), *loop_thread_times(pid))

    def __sub__(self, other: Usage) -> Usage:
        return Usage(
            self.cpu - other.cpu,
            self.loop_run - other.loop_run,
            self.loop_wait - other.loop_wait,
        )


async def run_phase(
    starters: list[Any], seconds: float, car_pid: int
) -> tuple[float, float, Usage, list[dict[str, Any]]]:
    """(window start, end, what carctl run used in it, what each flood did)."""
    procs = [p for start in starters for p in start()]
    for proc in procs:
        await asyncio.to_thread(_line, proc, "flooding")
    t0 = time.monotonic() + 0.5  # the edges, where floods start and stop, left out
    await asyncio.sleep(0.5)
    used0 = Usage.of(car_pid)
    await asyncio.sleep(seconds - 0.7)
    used, t1 = Usage.of(car_pid) - used0, time.monotonic()
    outputs = []
    for proc in procs:
        out, _ = await asyncio.to_thread(proc.communicate, timeout=120)
        outputs.append(json.loads(out.strip().splitlines()[-1]))
    return t0, t1, used, outputs


def _config(tmp: Path, lidar: str, vesc: str) -> Path:
    port = lidar.rsplit(":", 1)[1]
    path = tmp / "car.toml"
    path.write_text(
        f'[lidar]\nhost = "127.0.0.1"\nport = {port}\n[vesc]\nport = "{vesc}"\n'
        f'[web]\nport = 0\ntoken = "{TOKEN}"\n[paths]\ndata_dir = "{tmp / "data"}"\n'
        "[telemetry]\nenabled = false\n"
    )
    return path


async def measure(
    base: str, seconds: float, report: str, car_pid: int
) -> tuple[Legit, list[Any], dict[str, Any]]:
    """The legitimate client throughout, the phases one after another, the HUD's counts."""
    legit, stop, ready = Legit(base), asyncio.Event(), asyncio.Event()
    client = asyncio.create_task(legit.run(stop, ready))
    await asyncio.wait_for(ready.wait(), 30.0)
    await asyncio.sleep(SETTLE_S)
    windows = []
    for name, starters in phases(base, seconds, report):
        w0, w1, cpu, outputs = await run_phase(starters, seconds, car_pid)
        windows.append((name, w0, w1, cpu, outputs))
        await asyncio.sleep(SETTLE_S)
    stop.set()
    await client
    async with (
        aiohttp.ClientSession() as http,
        http.get(base + "/api/stats", headers={"Authorization": f"Bearer {TOKEN}"}) as r,
    ):
        stats = await r.json()
    return legit, windows, stats


def bench(seconds: float) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="hud-flood-"))
    csv = write_run(tmp / "data" / "telemetry", 30.0, 0)
    log_path, ticks_path = tmp / "commands.json", tmp / "ticker.json"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    dev = subprocess.Popen(
        [sys.executable, __file__, "--devices", str(log_path)],
        stdout=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    # Long enough for the whole run: start-up, the phases and their pauses.
    span = 60.0 + len(phases("", seconds, "")) * (seconds + SETTLE_S + 5.0)
    bare = _flood("ticker", "-", span)
    run: subprocess.Popen[str] | None = None
    stderr = (tmp / "carctl-run.log").open("w")
    try:
        lidar, vesc = _line(dev, "LiDAR: tcp://"), _line(dev, "VESC: ")
        run = subprocess.Popen(
            [sys.executable, "-m", "carctl", "run", "--config", str(_config(tmp, lidar, vesc))],
            stdout=subprocess.PIPE, stderr=stderr, text=True, env=env,
        )  # fmt: skip
        base = _line(run, "HUD: ").split("#")[0].rstrip("/")
        report = f"/api/runs/telemetry/{csv.name}/report"
        legit, windows, stats = asyncio.run(measure(base, seconds, report, run.pid))
    finally:
        for proc in (run, dev):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                proc.wait(timeout=20)
        stderr.close()
        bare.send_signal(signal.SIGTERM)
        ticks, _ = bare.communicate(timeout=20)  # a long line: read while it is written
    ticks_path.write_text(ticks.strip().splitlines()[-1])
    log = json.loads(log_path.read_text())
    log["ticker"] = json.loads(ticks_path.read_text())["times"]
    log_lines = len((tmp / "carctl-run.log").read_text().splitlines())
    return summarize(log, legit, windows, stats, log_lines)


def _window(t: np.ndarray, w0: float, w1: float) -> np.ndarray:
    return (t >= w0) & (t <= w1)


def summarize(
    log: dict[str, Any], legit: Legit, windows: list[Any], stats: dict[str, Any], log_lines: int
) -> dict[str, Any]:
    t = np.asarray(log["t"])
    modes = np.asarray(log["mode"])
    tel = np.asarray([x for x, _ in legit.telemetry])
    bare = np.asarray(log["ticker"])
    out: dict[str, Any] = {"phases": [], "hud_stats": stats, "vesc_timeouts": log["timeouts"]}
    quiet_rate = quiet_p99 = None
    for name, w0, w1, cpu, outputs in windows:
        inside = _window(t, w0, w1)
        times = t[inside]
        gaps = np.diff(times) * 1000.0
        rate = len(times) / (w1 - w0)
        p99 = float(np.percentile(gaps, 99)) if gaps.size else float("nan")
        if quiet_rate is None:
            quiet_rate, quiet_p99 = rate, p99
        holds = [(a, b) for a, b in legit.holds if a >= w0 and b <= w1]
        bare_gaps = np.diff(bare[_window(bare, w0, w1)]) * 1000.0
        phase = {
            "phase": name,
            "seconds": round(w1 - w0, 2),
            "commands_per_s": round(rate, 1),
            "rate_vs_quiet": round(rate / quiet_rate, 3),
            "gap_p50_ms": round(float(np.percentile(gaps, 50)), 2) if gaps.size else None,
            "gap_p99_ms": round(p99, 2),
            "gap_p99_minus_quiet_ms": round(p99 - (quiet_p99 or 0.0), 2),
            "gap_max_ms": round(float(gaps.max()), 2) if gaps.size else None,
            "telemetry_hz": round(int(_window(tel, w0, w1).sum()) / (w1 - w0), 1),
            "carctl_run_cpu_percent": round(100.0 * cpu.cpu / (w1 - w0), 1),
            "loop_running_ms_per_s": round(1000.0 * cpu.loop_run / (w1 - w0), 1),
            "loop_waiting_for_cpu_ms_per_s": round(1000.0 * cpu.loop_wait / (w1 - w0), 1),
            "bare_gap_p99_ms": round(float(np.percentile(bare_gaps, 99)), 2),
            "bare_gap_max_ms": round(float(bare_gaps.max()), 2),
            **_holds(t, modes, legit, holds),
            "floods": outputs,
        }
        out["phases"].append(phase)
    out["carctl_run_log_lines"] = log_lines
    out["legit_refused"] = legit.refused
    return out


def _holds(
    t: np.ndarray, modes: np.ndarray, legit: Legit, holds: list[tuple[float, float]]
) -> dict[str, Any]:
    """Did each hold drive (AUTONOMOUS seen, driving commands sent), and how fast did each
    release brake: ms from the release message to the first brake command, and how many
    driving commands slipped in between (one tick in flight at most)."""
    drove = 0
    latency: list[float] = []
    slipped: list[int] = []
    for pressed, released in holds:
        seen = [m for x, m in legit.telemetry if pressed + 0.3 <= x <= released]
        span = (t >= pressed + 0.3) & (t <= released)
        if "AUTONOMOUS" in seen and np.isin(modes[span], DRIVING).any():
            drove += 1
        after = np.flatnonzero(t >= released)
        brakes = after[modes[after] == "brake"]
        if brakes.size:
            first = int(brakes[0])
            latency.append((t[first] - released) * 1000.0)
            slipped.append(int(np.isin(modes[after[0] : first], DRIVING).sum()))
    return {
        "holds": len(holds),
        "holds_drove": drove,
        "release_to_brake_ms_max": round(max(latency), 2) if latency else None,
        "release_to_brake_ms_mean": round(float(np.mean(latency)), 2) if latency else None,
        "driving_commands_after_release_max": max(slipped) if slipped else None,
    }


def print_table(result: dict[str, Any]) -> None:
    cols = (
        "commands_per_s", "rate_vs_quiet", "gap_p99_ms", "gap_p99_minus_quiet_ms",
        "gap_max_ms", "bare_gap_p99_ms", "bare_gap_max_ms", "carctl_run_cpu_percent",
        "loop_running_ms_per_s", "loop_waiting_for_cpu_ms_per_s",
        "telemetry_hz", "holds", "holds_drove", "release_to_brake_ms_max",
        "driving_commands_after_release_max",
    )  # fmt: skip
    for phase in result["phases"]:
        print(phase["phase"])
        print("   " + "  ".join(f"{c}={phase[c]}" for c in cols))
        for flood in phase["floods"]:
            print("   flood:", json.dumps(flood))
    print("HUD stats:", json.dumps(result["hud_stats"]))
    print("carctl run log lines:", result["carctl_run_log_lines"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="per phase")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--devices", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.devices is not None:
        args.devices.write_text(json.dumps(asyncio.run(devices())))
        return 0
    result = bench(args.seconds)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print_table(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
