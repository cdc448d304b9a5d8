"""The QL hybrid outside what it was trained on: WF5's request stands. And training over
several tracks: references per (track, seed), validation on every track."""

from __future__ import annotations

import json

import numpy as np
import pytest

from carctl.config import Config
from carctl.learn.episodes import fast_stack
from carctl.learn.qlearn import AgentConfig, Curriculum, SeenRange, Trainer
from carctl.pipeline.learned.drivers import N_ACTIONS, NO_DELTA, QL_MODEL, FeatureBox, QlDriver
from carctl.pipeline.learned.mlp import Mlp
from carctl.sim.track import load_track
from carctl.sim.world import World
from tests.tune_track import write_oval


def test_the_box_holds_what_training_saw_with_its_slack() -> None:
    box = FeatureBox((0.0, 0.2), (0.5, 1.0), slack=0.05)
    assert box.holds(np.array([0.0, 0.2])) and box.holds(np.array([0.54, 1.04]))
    assert not box.holds(np.array([0.56, 0.5])) and not box.holds(np.array([0.1, 0.1]))
    again = FeatureBox.from_meta({"feature_ranges": box.to_json()})
    assert again == box
    assert FeatureBox.from_meta({}) is None  # an old model file: no fallback


def test_seen_range_is_the_box_of_the_decisions() -> None:
    seen = SeenRange(2)
    for s in ([0.1, 0.9], [0.3, 0.4], [0.2, 0.5]):
        seen.add(np.array(s))
    box = seen.box()
    assert box.low == (0.1, 0.4) and box.high == (0.3, 0.9) and seen.count == 3
    data = seen.to_json()
    assert data is not None and SeenRange.from_json(data).box() == box  # kept in checkpoints
    assert SeenRange(2).to_json() is None


def test_the_shipped_model_knows_its_training_range() -> None:
    meta = json.loads(QL_MODEL.with_suffix(".json").read_text())
    box = FeatureBox.from_meta(meta)
    assert box is not None and len(box.low) == len(meta["features"]["angles_deg"]) + 1


def _wild_net() -> Mlp:
    """A network that always wants -0.15 rad more steering: it crashes within a bend."""
    net = Mlp.create([9, 4, N_ACTIONS], np.random.default_rng(0))
    for w in net.weights:
        w[:] = 0.0
    net.biases[-1][0] = 10.0
    return net


def test_out_of_distribution_scans_fall_back_to_wf5() -> None:
    config = Config()
    meta = json.loads(QL_MODEL.with_suffix(".json").read_text())
    asked: list[int] = []

    def run(box: FeatureBox) -> tuple[QlDriver, object]:
        driver = QlDriver(
            config.car, net=_wild_net(), meta={**meta, "feature_ranges": box.to_json()}
        )
        greedy = driver.greedy
        driver.policy = lambda s: asked.append(1) or greedy(s)  # type: ignore[func-returns-value]
        world = World(load_track("seed"), config, seed=1)
        return driver, fast_stack(driver, config, world).run(
            1, track_name="seed", stop_on_trip=True
        )

    # Nothing is familiar: every decision is WF5's, and WF5 laps.
    driver, res = run(FeatureBox((2.0,) * 9, (3.0,) * 9))
    assert not asked and driver.fallbacks > 0 and driver.action == NO_DELTA
    assert res.crashes == 0 and res.completed == 1  # type: ignore[attr-defined]
    # Everything is familiar: the wild network steers, and it crashes (or trips).
    driver, res = run(FeatureBox((-1.0,) * 9, (2.0,) * 9))
    assert asked and driver.fallbacks == 0
    assert res.completed == 0  # type: ignore[attr-defined]


@pytest.mark.timeout(600)
def test_training_over_two_tracks_references_and_validates_each(tmp_path: object) -> None:
    from pathlib import Path

    from carctl.tune.cluster import connect

    oval = load_track(write_oval(Path(str(tmp_path)) / "oval.json"))
    cur = Curriculum(sector_episodes=2, lap_episodes=0, three_lap_episodes=0, eps_start=0.0)
    trainer = Trainer(
        [load_track("seed"), oval], Config(), cur, AgentConfig(seed=3), train_seeds=(1,), ref_laps=1
    )
    trainer.references()
    assert set(trainer.refs) == {(0, 1), (1, 1)}
    trainer.episode(0)
    trainer.episode(1)
    assert trainer.seen.count > 0
    keeper = Mlp.create([9, 4, N_ACTIONS], np.random.default_rng(1))
    for w in keeper.weights:
        w[:] = 0.0
    keeper.biases[-1][NO_DELTA] = 10.0
    trainer.nets = [keeper]
    trainer.state.candidates = [{"episode": 1, "average": 10.0}]
    with connect(2) as client:
        assert trainer.validate(seeds=(1,), laps=1, margins=(0.1, 0.2), client=client)
    row = trainer.state.validation[-1]
    assert row["clean"] and len(row["averages"]) == 2  # one per track
    assert row["averages"][1] < row["averages"][0]  # the oval laps faster than the seed track
