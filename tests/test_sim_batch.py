"""Batch runs in one warm process give the laps a run built from scratch gives."""

from __future__ import annotations

from typing import Any

from carctl.config import Config
from carctl.params import LiveParams, ParamStore
from carctl.sim.obstacles import parse_obstacles
from carctl.sim.runner import RunResult
from carctl.sim.track import load_track
from carctl.sim.world import World
from carctl.stack.batch import RunSpec, WorldFactory, run_many
from carctl.stack.fast import FastStack

SPECS = [
    RunSpec(laps=1, seed=0),
    RunSpec(laps=1, seed=1, params={"max_speed": 7.0, "general.dynamic_friction": 0.8}),
    RunSpec(driver="disparity", laps=1, seed=2, obstacles="auto:3:1"),
    RunSpec(laps=1, seed=3, mu=0.5, params={"general.dynamic_friction": 1.4}),  # crashes
]


def _from_scratch(spec: RunSpec) -> RunResult:
    """The run as ``carctl sim --headless`` builds it: everything new."""
    config = Config()
    track = load_track(spec.track)
    world = World(track, config, parse_obstacles(spec.obstacles, track), spec.mu, spec.seed)
    store = ParamStore(LiveParams())
    store.update({"general.driver": spec.driver, **spec.params})
    return FastStack(world, config, store).run(spec.laps, track_name=track.name)


def _contract(result: RunResult) -> dict[str, Any]:
    out = result.to_json()
    out.pop("wall_time_s")
    return out


def test_batch_runs_give_the_laps_of_runs_built_from_scratch() -> None:
    heard: list[RunSpec] = []
    results = run_many(SPECS, on_result=lambda spec, _: heard.append(spec))
    assert heard == SPECS
    assert [_contract(r) for r in results] == [_contract(_from_scratch(s)) for s in SPECS]
    # Both kinds of end were tried (the disparity run among obstacles may also get stuck).
    assert {"laps", "crash"} <= {r.ended for r in results}


def test_a_factory_shares_tracks_and_casters_and_no_state_between_trials() -> None:
    factory = WorldFactory()
    spec = RunSpec(laps=1, seed=4, obstacles="auto:2:0")
    first = factory.world(spec)
    second = factory.world(spec)
    assert first.track is second.track and first.lidar is second.lidar
    assert first.vehicle is not second.vehicle and first.rng is not second.rng
    # The same spec again, after another trial on the same track: the same result.
    again = run_many([spec, RunSpec(laps=1, seed=5), spec], factory)
    assert _contract(again[0]) == _contract(again[2])
    assert _contract(again[0]) != _contract(again[1])
