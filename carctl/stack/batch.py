"""Many independent fast-mode runs in one warm process, for tuning and learning.

A trial costs its simulated laps and little else: the :class:`WorldFactory` keeps what
does not change from one trial to the next — loaded tracks with their wall grids and
clearance fields, parsed obstacle sets, and ray casters with the cells they have already
indexed — and builds only the per-trial parts (the world's state and random generator,
the car's stack: driver, parameter store, supervisor, controller). Each trial starts from
scratch in every way that matters to its result: the same spec gives the same laps whether
it runs first, later, or alone in ``carctl sim --headless``.

    from carctl.stack.batch import RunSpec, run_many
    results = run_many([RunSpec(seed=s, params={"max_speed": 8.0}) for s in range(10)])
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from carctl.config import Config
from carctl.params import LiveParams, ParamStore
from carctl.sim import kernels
from carctl.sim.lidar import RayCaster
from carctl.sim.obstacles import Box, parse_obstacles
from carctl.sim.runner import RunResult, SimSession
from carctl.sim.track import Track, load_track
from carctl.sim.world import World, world_segments
from carctl.stack.fast import FastStack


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

    def stack(self, spec: RunSpec) -> FastStack:
        """The car's fast-mode stack (supervisor included) with a new driver and the
        spec's live parameters, on a fresh world."""
        store = ParamStore(LiveParams())
        store.update({"general.driver": spec.driver, **spec.params}, "batch")
        return FastStack(self.world(spec), self.config, store)

    def session(self, spec: RunSpec) -> SimSession:
        stack = self.stack(spec)
        track = self.track(spec.track)
        return stack.session(spec.laps, track_name=track.name, max_sim_time=spec.max_sim_time)

    def run(self, spec: RunSpec) -> RunResult:
        """One spec to its end, with the supervisor's trips in the result."""
        track = self.track(spec.track)
        return self.stack(spec).run(
            spec.laps, track_name=track.name, max_sim_time=spec.max_sim_time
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
        result = factory.run(spec)
        if on_result is not None:
            on_result(spec, result)
        out.append(result)
    return out
