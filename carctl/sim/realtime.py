"""The simulator in real time, in the terminal: the same session as fast mode, paced to
the wall clock inside the asyncio loop, with a status line once a second."""

from __future__ import annotations

import sys
from typing import TextIO

from carctl.clock import Clock, MonotonicClock
from carctl.sim.runner import RunResult, SimSession, lap_line

MAX_LAG_S = 0.25  # beyond this the simulation skips ahead instead of trying to catch up


async def run_realtime(
    session: SimSession, clock: Clock | None = None, out: TextIO = sys.stdout
) -> RunResult:
    """Run until the session ends (or the task is cancelled), at real-time speed."""
    clock = clock or MonotonicClock()
    world = session.world
    start = clock.now() - world.time
    next_status = world.time + 1.0
    while not session.done:
        for event in session.step():
            print(lap_line(event, world.timer.laps), file=out, flush=True)
        if world.time >= next_status:
            s = world.state
            lap_t = world.timer.current_lap_time(world.time)
            print(
                f"t={world.time:7.1f} s  v={s.speed:5.2f} m/s  steer={s.steering:+.3f} rad  "
                f"lap {len(world.timer.laps) + 1}: {lap_t:5.1f} s  "
                f"distance {world.distance:7.1f} m",
                file=out,
                flush=True,
            )
            next_status += 1.0
        ahead = world.time - (clock.now() - start)
        if ahead > 0:
            await clock.sleep(ahead)
        elif ahead < -MAX_LAG_S:
            start = clock.now() - world.time
    return session.result()
