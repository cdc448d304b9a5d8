"""Fast mode: the car's core on the simulated world, stepped as fast as the CPU allows.

Everything that reports a simulated lap — ``carctl sim --headless``, ``carctl bench``,
learning, tuning and the closed-loop tests — builds its car here. It is the car's own
:class:`~carctl.runtime.core.CarCore` (driver step, safety supervisor with its e-stop,
watchdogs and battery filter, control step) fed by in-process devices on the world's
clock; the simulated operator holds the dead-man (the simulator's autodrive). So a lap
figure always has the supervisor in the loop, and a tune that would trip the car's
emergency stop shows as ``safety_trips``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

from carctl.config import Config
from carctl.messages import MotorCommand
from carctl.params import ParamStore
from carctl.pipeline.base import Driver
from carctl.record.recorder import RunRecorder
from carctl.runtime.core import CarCore, Readings
from carctl.sim.inprocess import InProcessLidar, InProcessVesc
from carctl.sim.runner import RunResult, SimSession, lap_line, run_session
from carctl.sim.truth import with_sim_truth
from carctl.sim.world import World
from carctl.stack.trips import TripWatch
from carctl.telemetry import TelemetryFrame
from carctl.telemetry.sink import TelemetrySink

SAFETY_TRIP = "safety trip"  # how a run stopped at the supervisor's first trip ended


class StackPilot:
    """The simulator's :class:`~carctl.sim.runner.Pilot` for the car's own stack."""

    def __init__(self, core: CarCore, world: World) -> None:
        self.core = core
        self.world = world
        self.lidar = InProcessLidar(world)
        self.vesc = InProcessVesc(world)
        self.trips = TripWatch(core.events, world)
        self.on_tick_done: Callable[[World], None] | None = None

    @property
    def commanded_speed(self) -> float:
        return self.core.status.speed

    def on_scan(self, world: World) -> None:
        self.core.on_scan(self.lidar.take(), self.vesc.poll())

    def on_tick(self, world: World, dt: float) -> MotorCommand:
        readings = Readings(
            now=world.time,
            scan=self.lidar.latest,
            vesc=self.vesc.poll(),
            vesc_connected=True,
        )
        cmd = self.core.tick(readings, self._accept)
        self.trips.look()
        if self.on_tick_done is not None:
            self.on_tick_done(world)
        return cmd

    def _accept(self, command: MotorCommand) -> bool:
        self.vesc.commands += 1  # the session hands the returned command to the world
        return True


@dataclass
class FastOptions:
    """What a fast-mode run records besides its result."""

    telemetry: Path | None = None  # the CSV (statistics are kept either way when set)
    record: Path | None = None  # an MCAP recording
    started: datetime = field(default_factory=datetime.now)


class FastStack:
    """One simulated car in fast mode: world, in-process devices, the car's core, and what
    the run records. :meth:`close` is safe to call twice."""

    def __init__(
        self,
        world: World,
        config: Config,
        store: ParamStore,
        *,
        driver: Driver | None = None,
        options: FastOptions | None = None,
    ) -> None:
        opts = options or FastOptions()
        self.world = world
        self.config = config
        self.store = store
        self.core = CarCore(config, store, autodrive=True, driver=driver, lockstep=True)
        self.pilot = StackPilot(self.core, world)
        self.recorder: RunRecorder | None = None
        self.telemetry: TelemetrySink | None = None
        if opts.telemetry is not None:
            self.telemetry = TelemetrySink(config, opts.telemetry, opts.started)
            self.pilot.on_tick_done = self._sample
        if opts.record is not None:
            self.recorder = RunRecorder(config, store, lambda: world.time, lossless=True)
            self.recorder.driver_fresh = lambda: self.core.stepper.steps_since_reset == 0
            self.core.observers.append(self.recorder)
            self.recorder.start(opts.record)
        self._closed = False

    def session(
        self,
        laps: int,
        *,
        track_name: str,
        max_sim_time: float | None = None,
        watch_progress: bool = True,
    ) -> SimSession:
        return SimSession(
            self.world,
            self.pilot,
            laps,
            track_name=track_name,
            driver_name=self.core.driver.name,
            max_sim_time=max_sim_time,
            watch_progress=watch_progress,
        )

    def run(
        self,
        laps: int,
        *,
        track_name: str,
        on_lap: Callable[[str], None] | None = None,
        max_sim_time: float | None = None,
        stop_on_trip: bool = False,
    ) -> RunResult:
        """Drive until ``laps`` laps, a crash, a time cap or no progress — or, with
        ``stop_on_trip``, the supervisor's first trip (``ended: "safety trip"``: for
        searches and training, where a run the car's e-stop would stop has failed)."""
        session = self.session(laps, track_name=track_name, max_sim_time=max_sim_time)
        try:
            if stop_on_trip:
                self.run_until_trip(session, on_lap)
            result = run_session(session, on_lap)
        finally:
            self.close()
        return self.finish(result)

    def run_until_trip(
        self, session: SimSession, on_lap: Callable[[str], None] | None = None
    ) -> None:
        """Step ``session`` until it ends or the supervisor trips (which ends it)."""
        trips = self.pilot.trips  # counted after every control tick
        start = trips.count
        while not session.done:
            for event in session.step():
                if on_lap is not None:
                    on_lap(lap_line(event, session.world.timer.laps))
            if trips.count > start:
                session.referee.ended = SAFETY_TRIP

    def finish(self, result: RunResult) -> RunResult:
        """``result`` with the supervisor's trips of this run."""
        result.safety_trips = self.pilot.trips.to_json()
        return result

    def frame_now(self) -> TelemetryFrame:
        return with_sim_truth(
            self.core.telemetry_frame(self.world.time, self.pilot.vesc.latest), self.world
        )

    def _sample(self, world: World) -> None:
        sink = self.telemetry
        if sink is not None and sink.due(world.time):
            sink.sample(self.frame_now())

    def close(self) -> None:
        """The last telemetry row holds the end of the run; the recording is completed."""
        if self._closed:
            return
        self._closed = True
        if self.telemetry is not None:
            self.telemetry.sample(self.frame_now())
            self.telemetry.close()
        if self.recorder is not None:
            self.recorder.close()  # waits for the file's summary
