"""Fast mode: the controller and the simulated car stepped on one simulated clock.

No sockets and no sleeping, so it runs as fast as the CPU allows and is bit-for-bit
deterministic for a seed. Scans arrive at the LiDAR rate and control ticks at 100 Hz, in
time order, exactly as in real time.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

from carctl.messages import CONTROL_DT, MotorCommand
from carctl.sim.laptimer import LapEvent
from carctl.sim.world import World

STUCK_WINDOW_S = 15.0  # a car that gains less than STUCK_PROGRESS_M in this time is stuck
STUCK_PROGRESS_M = 1.0


class Pilot(Protocol):
    """Whatever decides the motor command in the simulator: the stack or an oracle."""

    def on_scan(self, world: World) -> None: ...

    def on_tick(self, world: World, dt: float) -> MotorCommand: ...


def format_lap_time(seconds: float) -> str:
    minutes, rest = divmod(seconds, 60.0)
    return f"{int(minutes)}:{rest:05.2f}"


def lap_line(event: LapEvent, laps: list[float]) -> str:
    avg = sum(laps) / len(laps)
    return f"Lap {event.number}: {format_lap_time(event.lap_time)}, average: {format_lap_time(avg)}"


@dataclass
class RunResult:
    """The headless contract's JSON, plus why the run ended and the supervisor's trips
    (``safety_trips``: their count and the first few with time, position and reason), and
    with other cars on the track the field's figures (``field`` in the JSON)."""

    track: str
    driver: str
    laps: list[float] = field(default_factory=list)
    crashes: int = 0
    completed: int = 0
    distance_m: float = 0.0
    v_max: float = 0.0
    v_avg: float = 0.0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    ended: str = ""
    crash: dict[str, Any] | None = None
    safety_trips: dict[str, Any] = field(default_factory=lambda: {"count": 0, "first": []})
    # With other cars on the track (``--opponents``): the field's figures, see
    # :meth:`carctl.sim.field.Scoreboard.to_json`; a car alone has no such key.
    field_figures: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        figures = out.pop("field_figures")
        if figures is not None:
            out["field"] = figures
        for key in ("distance_m", "v_max", "v_avg", "sim_time_s", "wall_time_s"):
            out[key] = round(out[key], 3)
        out["laps"] = [round(x, 3) for x in self.laps]
        return out


class Referee:
    """Decides when a run is over: laps done, a crash, a time cap, or no progress.

    Shared by fast mode and the real-time modes, so all of them end runs the same way.
    """

    def __init__(
        self,
        world: World,
        laps: int,
        *,
        track_name: str,
        driver_name: str,
        max_sim_time: float | None = None,
        watch_progress: bool = True,
    ) -> None:
        """``watch_progress``: end a run that makes no progress along the track (``stuck``,
        ``wrong way``); off for drives that go nowhere on purpose (the calibration)."""
        self.world = world
        self.laps = laps
        self.watch_progress = watch_progress
        self.track_name = track_name
        self.driver_name = driver_name
        self.cap = max_sim_time if max_sim_time is not None else 60.0 + laps * world.track.length
        self.ended = ""
        self._progress_t = world.time
        self._window_t = world.time
        self._s_prev, _ = world.track.progress(world.state.x, world.state.y)
        self._travelled = 0.0
        self._wall0 = time.perf_counter()

    @property
    def done(self) -> bool:
        return bool(self.ended)

    def check(self) -> None:
        """Call after every advance of the world."""
        world = self.world
        if len(world.timer.laps) >= self.laps:
            self.ended = "laps"
        elif world.crash is not None:
            self.ended = "crash"
        elif world.time >= self.cap:
            self.ended = "time limit"
        elif self.watch_progress and world.time - self._progress_t >= 1.0:
            self._check_progress()

    def _check_progress(self) -> None:
        world = self.world
        length = world.track.length
        s_now, _ = world.track.progress(world.state.x, world.state.y)
        self._travelled += (s_now - self._s_prev + length / 2) % length - length / 2
        self._s_prev = s_now
        self._progress_t = world.time
        if world.time - self._window_t >= STUCK_WINDOW_S:
            if self._travelled <= -STUCK_PROGRESS_M:
                self.ended = "wrong way"  # turned around: laps can no longer count
            elif self._travelled < STUCK_PROGRESS_M:
                self.ended = "stuck"
            self._travelled, self._window_t = 0.0, world.time

    def result(self) -> RunResult:
        world = self.world
        crash = world.crash
        laps_done = list(world.timer.laps)
        return RunResult(
            track=self.track_name,
            driver=self.driver_name,
            laps=laps_done,
            crashes=1 if crash else 0,
            completed=len(laps_done),
            distance_m=world.distance,
            v_max=world.v_max,
            v_avg=world.distance / world.time if world.time > 0 else 0.0,
            sim_time_s=world.time,
            wall_time_s=time.perf_counter() - self._wall0,
            ended=self.ended,
            crash=None if crash is None else crash.to_json(),
        )


@dataclass
class EventClock:
    """When a stepped run's next LiDAR scan and next control tick fall due: the run
    advances the world from one of these events to the next, never by a fixed step."""

    scan_dt: float
    next_scan: float
    next_tick: float

    EPS = 1e-9  # s: events this close to now are due now

    @classmethod
    def starting(cls, world: World) -> EventClock:
        return cls(1.0 / world.config.sim.lidar_rate, world.time, world.time)

    def scan_due(self, now: float) -> bool:
        """True (and the next scan scheduled) when a scan falls due at ``now``."""
        if self.next_scan > now + self.EPS:
            return False
        self.next_scan += self.scan_dt
        return True

    def tick_due(self, now: float) -> bool:
        """True (and the next tick scheduled) when a control tick falls due at ``now``."""
        if self.next_tick > now + self.EPS:
            return False
        self.next_tick += CONTROL_DT
        return True

    def until_next(self, now: float) -> float:
        """How far to advance the world from ``now`` to the next event."""
        return max(min(self.next_scan, self.next_tick) - now, self.EPS)


class SimSession:
    """One simulated run, advanced event by event (scans, control ticks) in time order.

    Fast mode calls :meth:`step` in a tight loop; the real-time terminal mode paces the
    same calls to the wall clock, so both produce the same laps.
    """

    def __init__(
        self,
        world: World,
        pilot: Pilot,
        laps: int,
        *,
        track_name: str,
        driver_name: str,
        max_sim_time: float | None = None,
        observer: Callable[[World], None] | None = None,
        watch_progress: bool = True,
    ) -> None:
        self.world = world
        self.pilot = pilot
        self.observer = observer
        self.referee = Referee(
            world,
            laps,
            track_name=track_name,
            driver_name=driver_name,
            max_sim_time=max_sim_time,
            watch_progress=watch_progress,
        )
        self._events = EventClock.starting(world)

    @property
    def done(self) -> bool:
        return self.referee.done

    @property
    def ended(self) -> str:
        return self.referee.ended

    def step(self) -> list[LapEvent]:
        """Handle the events due now, then advance the world to the next one."""
        world, clock = self.world, self._events
        now = world.time
        if clock.scan_due(now):
            self.pilot.on_scan(world)
        if clock.tick_due(now):
            world.command(self.pilot.on_tick(world, CONTROL_DT))
            if self.observer is not None:
                self.observer(world)
        events = world.advance(clock.until_next(now))
        self.referee.check()
        return events

    def result(self) -> RunResult:
        return self.referee.result()


def run_session(session: SimSession, on_lap: Callable[[str], None] | None = None) -> RunResult:
    """Step a session as fast as the CPU allows until its referee ends it."""
    while not session.done:
        for event in session.step():
            if on_lap is not None:
                on_lap(lap_line(event, session.world.timer.laps))
    return session.result()


def run_fast(
    world: World,
    pilot: Pilot,
    laps: int,
    *,
    track_name: str,
    driver_name: str,
    on_lap: Callable[[str], None] | None = None,
    max_sim_time: float | None = None,
) -> RunResult:
    """Drive as fast as the CPU allows until ``laps`` laps, a crash, or the car is stuck."""
    session = SimSession(
        world,
        pilot,
        laps,
        track_name=track_name,
        driver_name=driver_name,
        max_sim_time=max_sim_time,
    )
    return run_session(session, on_lap)
