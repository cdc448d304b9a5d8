"""Control-loop tick jitter with 0 and N HUD clients while the real-time simulator drives,
next to a bare asyncio loop's sleep lateness on the same machine.

The figure that matters is how late the 100 Hz control task wakes up compared with the time
it asked for: that is what other work on the event loop (the HUD's websockets, the
pipeline, the simulated devices) costs it. A bare loop doing nothing but the same 100 Hz
schedule shows what the machine and the kernel's timers cost alone; on a VM with poor timer
behaviour that floor is several milliseconds at p99, and no code in the process can be
better than it. Rounds interleave the conditions, so a burst of load from elsewhere hits
them alike.

The simulator runs as ``carctl sim --autodrive`` does (fake LiDAR over TCP, fake VESC on a
pty, carctl's runtime and HUD on 127.0.0.1, WF5 driving); the clients are websocket clients
in a child process (``bench/hud_rate.py --clients-only``), as browsers would be elsewhere.
The control task's sleeps are timed by wrapping the runtime's clock: same ``now()``, and
``sleep()`` records the wall-clock lateness when the control task calls it.

``.venv/bin/python bench/tick_jitter.py [--clients 5] [--seconds 8] [--rounds 2] [--json]``
"""

from __future__ import annotations

import argparse
import asyncio
import io
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from carctl.clock import Clock  # noqa: E402
from carctl.config import Config  # noqa: E402
from carctl.params import ParamStore  # noqa: E402
from carctl.runtime.loops import CONTROL_DT, Runtime  # noqa: E402
from carctl.sim.devices import SimulatedCar  # noqa: E402
from carctl.sim.runner import Referee  # noqa: E402
from carctl.sim.track import load_track  # noqa: E402
from carctl.sim.world import World  # noqa: E402
from carctl.stack.simulated import RealTimeOptions, run_protocol  # noqa: E402

CONTROL_TASK = "control loop"
TOKEN = "bench-token-0123456789"


class TimedClock:
    """The runtime's clock with the control task's sleeps timed on the wall clock."""

    def __init__(self, inner: Clock) -> None:
        self.inner = inner
        self.late_ms: list[float] | None = None  # None: not recording

    def now(self) -> float:
        return self.inner.now()

    async def sleep(self, seconds: float) -> None:
        task = asyncio.current_task()
        record = self.late_ms  # the list of this measurement, even if it ends meanwhile
        if record is None or task is None or task.get_name() != CONTROL_TASK:
            await self.inner.sleep(seconds)
            return
        due = time.perf_counter() + max(0.0, seconds)
        await self.inner.sleep(seconds)
        record.append((time.perf_counter() - due) * 1000.0)


async def bare_loop(seconds: float) -> list[float]:
    """Lateness (ms) of a bare 100 Hz schedule: nothing else runs on this loop."""
    late: list[float] = []
    due = time.perf_counter()
    end = due + seconds
    while due < end:
        due += CONTROL_DT
        await asyncio.sleep(max(0.0, due - time.perf_counter()))
        late.append((time.perf_counter() - due) * 1000.0)
    return late


def stats(late: list[float], seconds: float) -> dict[str, float]:
    ordered = sorted(late)

    def pct(q: float) -> float:
        return round(ordered[min(len(ordered) - 1, int(len(ordered) * q))], 2)

    return {
        "ticks": len(late),
        "hz": round(len(late) / seconds, 1),
        "p50_ms": pct(0.5),
        "p99_ms": pct(0.99),
        "max_ms": round(ordered[-1], 2),
        "mean_ms": round(statistics.mean(late), 2),
    }


async def clients_for(url: str, clients: int, seconds: float) -> asyncio.subprocess.Process:
    return await asyncio.create_subprocess_exec(
        sys.executable, str(ROOT / "bench" / "hud_rate.py"), "--clients-only", url,
        "--clients", str(clients), "--seconds", str(seconds), "--token", TOKEN,
        stdout=asyncio.subprocess.PIPE,
    )  # fmt: skip


async def measure(args: argparse.Namespace) -> dict[str, Any]:
    alone = stats(await bare_loop(args.seconds), args.seconds)  # nothing else in the process
    base = Config()
    config = base.model_copy(
        update={"web": base.web.model_copy(update={"port": 0, "token": TOKEN})}
    )
    world = World(load_track("seed"), config, [], seed=0)
    referee = Referee(world, 100000, track_name="seed", driver_name="wf5")
    stop = asyncio.Event()
    ready: asyncio.Future[Runtime] = asyncio.get_running_loop().create_future()
    out = io.StringIO()

    def on_ready(car: SimulatedCar, runtime: Runtime | None) -> None:
        assert runtime is not None
        ready.set_result(runtime)

    sim = asyncio.create_task(
        run_protocol(
            world,
            config,
            ParamStore(),
            referee,
            RealTimeOptions(
                autodrive=True,
                until_done=False,
                on_ready=on_ready,
                stop=stop,
                out=out,
                hud=True,
            ),
        )
    )
    runs: dict[str, list[dict[str, float]]] = {
        "bare_alone": [alone],
        "bare": [],
        "hud_0": [],
        f"hud_{args.clients}": [],
    }
    rates: list[float] = []
    try:
        runtime = await asyncio.wait_for(ready, 15.0)
        url = next(ln[5:] for ln in out.getvalue().splitlines() if ln.startswith("HUD: "))
        ws_url = url.split("/#", 1)[0].replace("http", "ws", 1) + "/ws"
        timed = TimedClock(runtime.clock)
        runtime.clock = timed  # the control task reads the attribute every tick
        await asyncio.sleep(2.0)  # up to speed
        for _ in range(args.rounds):
            # The bare loop cannot pause the simulator, so it runs in a child process.
            bare = await asyncio.create_subprocess_exec(
                sys.executable, __file__, "--bare-only", "--seconds", str(args.seconds),
                stdout=asyncio.subprocess.PIPE,
            )  # fmt: skip
            bare_out, _ = await bare.communicate()
            runs["bare"].append(json.loads(bare_out))

            timed.late_ms = []
            await asyncio.sleep(args.seconds)
            runs["hud_0"].append(stats(timed.late_ms, args.seconds))

            child = await clients_for(ws_url, args.clients, args.seconds + 1.5)
            await asyncio.sleep(1.0)  # connected and receiving before timing
            timed.late_ms = []
            await asyncio.sleep(args.seconds)
            runs[f"hud_{args.clients}"].append(stats(timed.late_ms, args.seconds))
            timed.late_ms = None
            got, _ = await child.communicate()
            rates.extend(t / (args.seconds + 1.5) for t, _ in json.loads(got))
        moved = world.distance
    finally:
        stop.set()
        await asyncio.wait_for(sim, 15.0)
    if moved < 10.0:
        raise RuntimeError(f"the simulated car drove only {moved:.1f} m: not a driving run")
    return {
        "seconds": args.seconds,
        "rounds": args.rounds,
        "clients": args.clients,
        "distance_m": round(moved, 1),
        "telemetry_hz_min": round(min(rates), 1),
        "runs": runs,
    }


def table(report: dict[str, Any]) -> str:
    lines = [
        "| condition | round | ticks/s | p50 ms | p99 ms | max ms |",
        "|---|---|---|---|---|---|",
    ]
    names = {
        "bare_alone": "bare asyncio loop, before the simulator starts",
        "bare": "bare asyncio loop in a child process, beside the simulator",
    }
    for key, rounds in report["runs"].items():
        label = names.get(key, f"control loop, sim driving, {key.split('_')[-1]} HUD clients")
        for i, s in enumerate(rounds, 1):
            lines.append(
                f"| {label} | {i} | {s['hz']} | {s['p50_ms']} | {s['p99_ms']} | {s['max_ms']} |"
            )
    lines.append(
        f"telemetry to each of {report['clients']} clients: ≥ {report['telemetry_hz_min']} Hz"
    )
    return "\n".join(lines)


async def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--clients", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--bare-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.bare_only:
        print(json.dumps(stats(await bare_loop(args.seconds), args.seconds)))
        return 0
    report = await measure(args)
    print(json.dumps(report) if args.json else table(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(asyncio.run(main()))
