"""Head-to-head in fast mode: our car and opponents on one track, each a whole car.

Every opponent is built like our car (:class:`~carctl.stack.fast.FastStack`: its own
driver, parameter store, supervisor and controller, on its own world) and placed a start
gap ahead; :class:`~carctl.sim.field.Field` joins the worlds. ``--opponents SPEC`` names
an opponent as ``DRIVER[:NAME=VALUE,...]``: live parameters (``max_speed=6``,
``race.race_speed_scale=0.8``) and two keys of the grid, ``gap`` (m ahead of our car) and
``name``.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from carctl.config import Config
from carctl.errors import UsageError
from carctl.params import LiveParams, ParamError, ParamStore, parse_value, resolve
from carctl.pipeline.base import Driver
from carctl.pipeline.registry import DRIVERS
from carctl.sim.field import Field, FieldSession
from carctl.sim.lidar import RayCaster
from carctl.sim.obstacles import Box
from carctl.sim.runner import RunResult, lap_line
from carctl.sim.track import Track
from carctl.sim.world import World, world_segments
from carctl.stack.fast import FastOptions, FastStack

EGO = "ego"
GRID_KEYS = ("gap", "name")
MIN_SPACING = 0.3  # m between two cars' bumpers on the grid


@dataclass(frozen=True)
class OpponentSpec:
    """One opponent: its driver, its live parameters (``group.name`` keys), how far ahead
    of our car it starts (None: its place in the list × the start gap) and its name."""

    driver: str = "wf5"
    params: Mapping[str, Any] = field(default_factory=dict)
    gap: float | None = None
    name: str = ""

    def describe(self) -> str:
        sets = ",".join(f"{k}={v}" for k, v in self.params.items())
        return f"{self.driver}:{sets}" if sets else self.driver


def parse_opponent(text: str, source: str = "--opponents") -> OpponentSpec:
    """``DRIVER[:NAME=VALUE,...]``; an unknown driver or parameter stops with the reason."""
    driver, _, rest = text.strip().partition(":")
    if driver not in DRIVERS:
        raise UsageError(source, text, f"unknown driver {driver!r} (known: {', '.join(DRIVERS)})")
    params: dict[str, Any] = {}
    gap: float | None = None
    name = ""
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(source, text, f"expected NAME=VALUE, not {item!r}")
        if key == "gap":
            try:
                gap = float(value)
            except ValueError:
                why = f"gap must be a number of metres: {value!r}"
                raise UsageError(source, text, why) from None
        elif key == "name":
            name = value.strip()
            if not name.isidentifier() or name == EGO:
                raise UsageError(source, text, f"name must be a word other than {EGO!r}")
        else:
            g, p = resolve(key, source)
            params[f"{g}.{p}"] = parse_value(value.strip())
    spec = OpponentSpec(driver, params, gap, name)
    try:
        store_for(spec)  # values checked now, not at the start of the run
    except ParamError as exc:
        raise UsageError(source, text, str(exc)) from None
    return spec


def store_for(spec: OpponentSpec) -> ParamStore:
    store = ParamStore(LiveParams())
    store.update({"general.driver": spec.driver, **spec.params}, "--opponents")
    return store


@dataclass(frozen=True)
class FieldPlan:
    """The grid: each opponent with its name and its distance ahead of our car."""

    specs: list[OpponentSpec]
    names: list[str]
    gaps: list[float]


def plan_grid(
    specs: list[OpponentSpec], start_gap: float, track: Track, car_length: float
) -> FieldPlan:
    """Names and start gaps, refused when two cars would overlap or the grid would not fit
    on the track."""
    names, gaps = [], []
    for k, spec in enumerate(specs, start=1):
        names.append(spec.name or f"opp{k}")
        gaps.append(spec.gap if spec.gap is not None else k * start_gap)
    if len(set(names)) != len(names):
        raise UsageError("--opponents", ",".join(names), "two opponents have the same name")
    spots = sorted([0.0, *gaps])
    room = car_length + MIN_SPACING
    for a, b in itertools.pairwise(spots):
        if b - a < room:
            why = f"cars closer than {room:.2f} m on the grid"
            raise UsageError("--opponents", f"gap={b:g}", why)
    if spots[0] < 0.0 or spots[-1] > track.length - room:
        raise UsageError("--opponents", f"gap={spots[-1]:g}", "must be within the lap, ahead of us")
    return FieldPlan(list(specs), names, gaps)


class FieldStack:
    """Our car (``ego``) and its opponents in fast mode, each a :class:`FastStack`."""

    def __init__(
        self,
        track: Track,
        config: Config,
        store: ParamStore,
        plan: FieldPlan,
        *,
        obstacles: list[Box] | None = None,
        mu: float | None = None,
        seed: int = 0,
        driver: Driver | None = None,
        lidar: RayCaster | None = None,
        options: FastOptions | None = None,
    ) -> None:
        self.plan = plan
        self.track = track
        grid = Grid([EGO, *plan.names], [0.0, *plan.gaps])
        self.field = build_field(track, config, grid, obstacles, mu=mu, seed=seed, lidar=lidar)
        worlds = self.field.worlds
        self.stacks = [FastStack(worlds[0], config, store, driver=driver, options=options)]
        self.stacks += [
            FastStack(w, config, store_for(spec))
            for w, spec in zip(worlds[1:], plan.specs, strict=True)
        ]

    @property
    def ego(self) -> FastStack:
        return self.stacks[0]

    def session(
        self,
        laps: int,
        *,
        track_name: str,
        max_sim_time: float | None = None,
        observer: Callable[[Field], None] | None = None,
    ) -> FieldSession:
        return FieldSession(
            self.field,
            [s.pilot for s in self.stacks],
            laps,
            track_name=track_name,
            driver_name=self.ego.core.driver.name,
            max_sim_time=max_sim_time,
            observer=observer,
        )

    def run(
        self,
        laps: int,
        *,
        track_name: str,
        on_lap: Callable[[str], None] | None = None,
        max_sim_time: float | None = None,
        observer: Callable[[Field], None] | None = None,
    ) -> RunResult:
        """Until our car's referee ends the run (laps, its crash or contact, a cap, stuck)."""
        session = self.session(
            laps, track_name=track_name, max_sim_time=max_sim_time, observer=observer
        )
        while not session.done:
            for event in session.step():
                if on_lap is not None:
                    on_lap(lap_line(event, session.world.timer.laps))
        return self.finish(session.result())

    def finish(self, result: RunResult) -> RunResult:
        """``result`` with our supervisor's trips, and per car its driver, parameters and
        trips in the field's figures."""
        result = self.ego.finish(result)
        figures = result.field_figures or {}
        cars: list[dict[str, Any]] = figures.get("cars", [])
        for car, stack in zip(cars, self.stacks, strict=True):
            car["driver"] = stack.core.driver.name
            car["safety_trips"] = stack.pilot.trips.to_json()
        for car, spec, gap in zip(cars[1:], self.plan.specs, self.plan.gaps, strict=True):
            car["spec"] = spec.describe()
            car["start_gap_m"] = gap
        for stack in self.stacks:
            stack.close()
        return result


@dataclass(frozen=True)
class Grid:
    """The cars' names and their start distances ahead of the first car's start."""

    names: list[str]
    starts: list[float]


def build_field(
    track: Track,
    config: Config,
    grid: Grid,
    obstacles: list[Box] | None = None,
    *,
    mu: float | None = None,
    seed: int = 0,
    lidar: RayCaster | None = None,
) -> Field:
    """A world per car of ``grid`` on one track (one shared ray caster for the static
    walls and boxes), each car at rest on the centre line at its start."""
    boxes = list(obstacles or [])
    caster = lidar or RayCaster(world_segments(track, boxes))
    worlds = []
    for k, ahead in enumerate(grid.starts):
        w = World(track, config, boxes, mu=mu, seed=opponent_seed(seed, k), lidar=caster)
        if k > 0:
            pose = track.pose_at(track_start(track) + ahead)
            w.place(pose.x, pose.y, pose.yaw)
        worlds.append(w)
    return Field(worlds, grid.names, grid.starts)


def car_grid(cars: int, start_gap: float, track: Track, car_length: float) -> Grid:
    """``cars`` cars ``start_gap`` apart, named car1, car2, …, refused when they overlap
    or do not fit on the track (the same rules as the opponents' grid)."""
    if cars < 1:
        raise UsageError("--cars", str(cars), "must be at least 1")
    plan = plan_grid([OpponentSpec() for _ in range(cars - 1)], start_gap, track, car_length)
    return Grid([f"car{k + 1}" for k in range(cars)], [0.0, *plan.gaps])


def track_start(track: Track) -> float:
    """Arc length of our car's start pose (1 m before the line)."""
    start = track.start_pose()
    s, _ = track.progress(start.x, start.y)
    return s


def opponent_seed(seed: int, k: int) -> int:
    """Each car's LiDAR noise its own, all from the run's seed (car 0 keeps it)."""
    return seed if k == 0 else seed * 1_000_003 + 7_919 * k
