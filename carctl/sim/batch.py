"""Many independent fast-mode runs in one warm process, for tuning and learning.

A trial costs its simulated laps and little else: the :class:`WorldFactory` keeps what
does not change from one trial to the next — loaded tracks with their wall grids and
clearance fields, parsed obstacle sets, and ray casters with the cells they have already
indexed — and builds only the per-trial parts (the world's state and random generator,
the driver, the parameter store, the controller). Each trial starts from scratch in every
way that matters to its result: the same spec gives the same laps whether it runs first,
later, or alone in ``carctl sim --headless``.

    from carctl.sim.batch import RunSpec, run_many
    results = run_many([RunSpec(seed=s, params={"max_speed": 8.0}) for s in range(10)])
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from carctl.config import Config
from carctl.control import Controller
from carctl.params import LiveParams, ParamStore
from carctl.pipeline.registry import make_driver
from carctl.sim import kernels
from carctl.sim.lidar import RayCaster
from carctl.sim.obstacles import Box, parse_obstacles
from carctl.sim.runner import RunResult, SimSession, StackPilot, run_session
from carctl.sim.track import Track, load_track
from carctl.sim.world import World, world_segments


@dataclass(frozen=True)
class RunSpec:
    """One fast-mode run, as ``carctl sim --headless`` takes it on its command line:
    ``track`` (name or file), ``driver``, ``laps``, ``seed``, the floor's ``mu`` (None:
    the configuration's), ``obstacles`` (``auto:N[:SEED]`` or a file), live ``params``
    (``{"max_speed": 8.0, "general.dynamic_friction": 0.8}``) and a time cap."""

    track: str | Path = "seed"
    driver: str = "wf5"
    laps: int = 1
    seed: int = 0
    mu: float | None = None
    obstacles: str | None = None
    params: Mapping[str, object] = field(default_factory=dict)
    max_sim_time: float | None = None


class WorldFactory:
    """Worlds, pilots and sessions for run specs, with the costly parts shared."""

    def __init__(self, config: Config | None = None, compiled: bool | None = None) -> None:
        """``compiled``: ray casting with the numba kernel (the same ranges, faster once
        loaded); by default whenever numba is installed (see :mod:`carctl.sim.kernels`)."""
        self.config = config or Config()
        self.compiled = kernels.available() if compiled is None else compiled
        self._tracks: dict[str, Track] = {}
        self._obstacles: dict[tuple[str, str], list[Box]] = {}
        self._casters: dict[tuple[str, str], RayCaster] = {}

    def track(self, spec: str | Path) -> Track:
        key = str(spec)
        if key not in self._tracks:
            self._tracks[key] = load_track(spec)
        return self._tracks[key]

    def world(self, spec: RunSpec) -> World:
        """A fresh world for ``spec``: the car at the start, its own generator."""
        key = (str(spec.track), spec.obstacles or "")
        track = self.track(spec.track)
        if key not in self._obstacles:
            boxes = parse_obstacles(spec.obstacles, track)
            self._obstacles[key] = boxes
            segments = world_segments(track, boxes)
            self._casters[key] = RayCaster(segments, compiled=self.compiled)
        return World(
            track,
            self.config,
            self._obstacles[key],
            mu=spec.mu,
            seed=spec.seed,
            lidar=self._casters[key],
        )

    def pilot(self, spec: RunSpec) -> StackPilot:
        """The car's stack with a new driver and the spec's live parameters."""
        store = ParamStore(LiveParams())
        store.update({"general.driver": spec.driver, **spec.params}, "batch")
        driver = make_driver(spec.driver, self.config.car)
        return StackPilot(driver, store, Controller(self.config.car))

    def session(self, spec: RunSpec) -> SimSession:
        track = self.track(spec.track)
        return SimSession(
            self.world(spec),
            self.pilot(spec),
            spec.laps,
            track_name=track.name,
            driver_name=spec.driver,
            max_sim_time=spec.max_sim_time,
        )


def run_many(
    specs: Iterable[RunSpec],
    factory: WorldFactory | None = None,
    on_result: Callable[[RunSpec, RunResult], None] | None = None,
) -> list[RunResult]:
    """Run every spec to its end, one after the other in this process, sharing
    ``factory`` (a new one by default); ``on_result`` hears each result as it comes."""
    factory = factory or WorldFactory()
    out = []
    for spec in specs:
        result = run_session(factory.session(spec))
        if on_result is not None:
            on_result(spec, result)
        out.append(result)
    return out
