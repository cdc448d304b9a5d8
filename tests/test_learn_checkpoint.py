"""Q-learning checkpoints resume exactly, and the reward curve renders."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from carctl.config import Config
from carctl.learn.curve import moving_average, render_curve
from carctl.learn.qlearn import (
    AgentConfig,
    Curriculum,
    EpisodeLog,
    Trainer,
    TrainerOptions,
    load_checkpoint,
    save_checkpoint,
)
from carctl.sim.track import load_track


def _trainer() -> Trainer:
    cur = Curriculum(sector_episodes=4, lap_episodes=0, three_lap_episodes=0, eps_start=0.5)
    cfg = AgentConfig(warmup=8, batch=8, seed=11)
    return Trainer(
        load_track(None), Config(), cur, cfg, TrainerOptions(train_seeds=(1,), ref_laps=1)
    )


def test_resumed_training_continues_exactly(tmp_path: Path) -> None:
    a = _trainer()
    a.references()
    for e in range(3):
        a.state.history.append(a.episode(e))
        a.state.episode += 1
    assert len(a.agent.memory) > 8 and a.agent.updates > 0  # it really learned something
    a.state.candidates = [{"episode": 2, "average": 19.9}]  # kept for the final validation
    a.nets = [a.agent.online.copy()]
    save_checkpoint(tmp_path / "ck", a)
    b = _trainer()
    b.refs = a.refs  # the same WF5 reference; episodes copy its snapshots
    load_checkpoint(tmp_path / "ck", b)
    assert b.state.episode == 3 and b.state.history == a.state.history
    assert b.agent.updates == a.agent.updates and len(b.agent.memory) == len(a.agent.memory)
    assert b.state.candidates == a.state.candidates and len(b.nets) == 1
    assert all(
        np.array_equal(x, y) for x, y in zip(a.nets[0].weights, b.nets[0].weights, strict=True)
    )
    # The next episode is the same whether training went on or was resumed.
    la, lb = a.episode(3), b.episode(3)
    assert la == lb
    for wa, wb in zip(a.agent.online.weights, b.agent.online.weights, strict=True):
        assert np.array_equal(wa, wb)


def test_reward_curve_is_valid_svg() -> None:
    history = [
        EpisodeLog(i, "sector" if i < 30 else "lap", float(np.sin(i / 5.0)), 2, i % 7 == 0, 0.1)
        for i in range(50)
    ]
    svg = render_curve(history)
    root = ET.fromstring(svg)
    assert root.tag.endswith("svg")
    assert svg.count("<circle") == 50 and "<polyline" in svg
    assert ">sector<" in svg and ">lap<" in svg
    assert moving_average([1.0, 2.0, 3.0, 4.0], 2) == [1.0, 1.5, 2.5, 3.5]
