"""The simulated floor's friction map: patches in space, and patches in time (rain that
starts mid-run)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from carctl.config import Config, MuPatch
from carctl.errors import UsageError
from carctl.sim.friction import MuMap, read_mu_map
from carctl.sim.track import load_track
from carctl.sim.world import World


def test_a_patch_holds_inside_its_circle_and_the_last_one_wins() -> None:
    m = MuMap(0.9, [MuPatch(x=0, y=0, radius=2, mu=0.6), MuPatch(x=1, y=0, radius=0.5, mu=0.4)])
    assert m.at(0.0, 0.0) == 0.6
    assert m.at(1.2, 0.0) == 0.4
    assert m.at(5.0, 0.0) == 0.9


def test_a_timed_patch_holds_only_from_its_start_to_its_end() -> None:
    m = MuMap(0.9, [MuPatch(x=0, y=0, radius=500, mu=0.6, start=60.0, end=120.0)])
    assert m.at(0.0, 0.0, 59.99) == 0.9
    assert m.at(0.0, 0.0, 60.0) == 0.6
    assert m.at(0.0, 0.0, 119.9) == 0.6
    assert m.at(0.0, 0.0, 120.0) == 0.9


def test_the_world_reads_the_friction_at_its_time() -> None:
    base = Config()
    rain = [MuPatch(x=0, y=0, radius=1000, mu=0.5, start=0.05)]
    cfg = base.model_copy(update={"sim": base.sim.model_copy(update={"mu_patches": rain})})
    world = World(load_track("seed"), cfg, seed=0)
    world.advance(0.01)
    assert world.vehicle.mu == 0.9
    for _ in range(10):
        world.advance(0.01)
    assert world.vehicle.mu == 0.5


def test_a_patch_that_ends_before_it_starts_is_refused(tmp_path: Path) -> None:
    f = tmp_path / "rain.json"
    f.write_text(json.dumps([{"x": 0, "y": 0, "radius": 5, "mu": 0.5, "start": 10, "end": 5}]))
    with pytest.raises(UsageError, match="must be after start"):
        read_mu_map(f)


def test_the_bench_rain_file_loads() -> None:
    patches = read_mu_map(Path(__file__).parent.parent / "bench" / "rain_seed.json")
    assert len(patches) == 1 and patches[0].start == 60.0 and patches[0].mu == 0.6
