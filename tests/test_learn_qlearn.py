"""Q-learning pieces: the seed's reward, action decoding, replay memory, the update."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from carctl.config import Config
from carctl.learn.qlearn import (
    CLEAN_BONUS,
    Agent,
    AgentConfig,
    Curriculum,
    ReplayMemory,
    Trainer,
    sector_reward,
)
from carctl.messages import FloatArray
from carctl.pipeline.learned.drivers import N_ACTIONS, NO_DELTA, decode_action
from carctl.pipeline.learned.mlp import Mlp, train_selected
from carctl.sim.track import load_track
from carctl.tune.cluster import connect


def test_reward_values() -> None:
    # Matching WF5 is slightly negative: the 0.05 s margin must be beaten.
    assert sector_reward(2.0, 2.0) == pytest.approx((0.95**3 - 1.0) / 5.0)
    assert sector_reward(2.0, 1.95) == pytest.approx(0.0)
    assert sector_reward(3.0, 1.95) == pytest.approx((2.0**3 - 1.0) / 5.0)  # 1.05 s faster
    assert sector_reward(2.0, 2.95) == pytest.approx(-0.2)  # 0.95 s slower
    # Monotonic: faster is always better.
    times = np.linspace(1.0, 4.0, 31)
    values = [sector_reward(2.5, float(t)) for t in times]
    assert all(a > b for a, b in itertools.pairwise(values))
    # A clean sector at WF5's pace earns more than a crash (0): crashing never pays.
    assert sector_reward(2.0, 2.0) + CLEAN_BONUS > 0.0


def test_action_decoding() -> None:
    table = [decode_action(a) for a in range(N_ACTIONS)]
    assert N_ACTIONS == 6
    assert table == [
        (-0.15, 0.0),
        (-0.15, 1.0),
        (0.0, 0.0),
        (0.0, 1.0),
        (0.15, 0.0),
        (0.15, 1.0),
    ]
    assert decode_action(NO_DELTA) == (0.0, 0.0)
    for bad in (-1, 6):
        with pytest.raises(ValueError):
            decode_action(bad)


def test_replay_memory_ring_and_sampling() -> None:
    mem = ReplayMemory(capacity=4, state_size=2)
    for i in range(6):
        mem.push(np.array([i, i]), i % 3, float(i), np.array([i + 1, i + 1]), i == 5)
    assert len(mem) == 4 and mem.head == 2
    # The two oldest (0, 1) were overwritten by 4 and 5.
    assert sorted(mem.rewards.tolist()) == [2.0, 3.0, 4.0, 5.0]
    s, a, r, s2, d = mem.sample(64, np.random.default_rng(0))
    assert s.shape == (64, 2) and a.shape == (64,)
    assert np.all(s2[:, 0] == s[:, 0] + 1) and np.all(r == s[:, 0])
    assert np.all(d == (r == 5.0)) and np.all(a == r.astype(int) % 3)
    copy = ReplayMemory(capacity=4, state_size=2)
    copy.restore(mem.arrays(), mem.head)
    assert len(copy) == 4 and np.array_equal(copy.states, mem.states)


class Sgd:
    """Plain gradient descent with step 1: the update is the gradient itself."""

    def step(self, params: list[FloatArray], grads: list[FloatArray]) -> None:
        for p, g in zip(params, grads, strict=True):
            p -= g


def test_train_selected_matches_numerical_gradient() -> None:
    rng = np.random.default_rng(1)
    net = Mlp.create([3, 5, 4, 2], rng)
    x = rng.normal(size=(6, 3))
    a = rng.integers(0, 2, 6)
    y = rng.normal(size=6) * 0.1  # small errors: the Huber loss is quadratic here

    def loss(n: Mlp) -> float:
        q = n.forward(x)[np.arange(6), a]
        return float(np.mean(0.5 * (q - y) ** 2))

    eps = 1e-6
    w = net.weights[1]
    numeric = np.zeros_like(w)
    for idx in np.ndindex(w.shape):
        w[idx] += eps
        up = loss(net)
        w[idx] -= 2 * eps
        down = loss(net)
        w[idx] += eps
        numeric[idx] = (up - down) / (2 * eps)
    before = net.copy()
    train_selected(net, Sgd(), x, a, y)
    analytic = before.weights[1] - net.weights[1]
    assert np.allclose(analytic, numeric, atol=1e-6)


def _toy_run(seed: int) -> tuple[float, float, Mlp]:
    """A contextual bandit: the best action is the index of the largest of the first six
    inputs. Returns greedy accuracy before and after 1500 steps, and the network."""
    cfg = AgentConfig(
        gamma=0.0, lr=3e-3, batch=32, warmup=64, target_sync=50, margin=0.0, seed=seed
    )
    agent = Agent(9, N_ACTIONS, cfg)
    rng = np.random.default_rng(seed + 100)
    test_x = rng.uniform(size=(300, 9))

    def accuracy() -> float:
        picks = np.argmax(agent.online.forward(test_x), axis=1)
        return float(np.mean(picks == np.argmax(test_x[:, :6], axis=1)))

    before = accuracy()
    for _ in range(1500):
        s = rng.uniform(size=9)
        a = agent.act(s, 0.5)
        r = 1.0 if a == int(np.argmax(s[:6])) else 0.0
        agent.remember(s, a, r, s, True)
        agent.learn()
    assert math.isfinite(agent.last_loss)
    return before, accuracy(), agent.online


def test_tiny_training_run_improves_a_toy_objective() -> None:
    before, after, net = _toy_run(3)
    assert before < 0.45 and after > 0.7, (before, after)
    # Deterministic: the same seed trains the same network, bit for bit.
    _, again, net2 = _toy_run(3)
    assert again == after
    assert all(np.array_equal(w1, w2) for w1, w2 in zip(net.weights, net2.weights, strict=True))


def test_curriculum_order_and_epsilon() -> None:
    cur = Curriculum(sector_episodes=10, lap_episodes=5, three_lap_episodes=2)
    phases = [cur.phase(e) for e in range(cur.total)]
    assert phases == ["sector"] * 10 + ["lap"] * 5 + ["3laps"] * 2
    assert cur.epsilon(0) == pytest.approx(cur.eps_start)
    assert cur.epsilon(15) == pytest.approx(cur.eps_end)
    assert cur.epsilon(16) == pytest.approx(cur.eps_end)
    assert cur.epsilon(5) < cur.epsilon(4)


def _sector_trainer() -> Trainer:
    cur = Curriculum(sector_episodes=1, lap_episodes=0, three_lap_episodes=0, eps_start=0.0)
    cfg = AgentConfig(warmup=10_000, seed=5)  # no updates: only what is stored is looked at
    trainer = Trainer(load_track(None), Config(), cur, cfg, train_seeds=(1,), ref_laps=1)
    trainer.references()
    return trainer


def test_every_decision_of_a_sector_earns_its_reward() -> None:
    trainer = _sector_trainer()
    log = trainer.episode(0)
    assert not log.crashed and log.sectors == 2
    mem = trainer.agent.memory
    rewards = mem.rewards[: len(mem)]
    # Two sectors of ~2.4 s at 0.2 s per decision: ~20 stored transitions, each carrying
    # the reward of the sector it was decided in, never 0 as if nothing happened.
    assert len(mem) >= 10 and not mem.dones[: len(mem)].any()
    # The untrained network keeps WF5's output and a sector episode continues WF5's own
    # run exactly, so both sectors take WF5's time: each decision earns R(T, T) + bonus.
    same = sector_reward(1.0, 1.0) + CLEAN_BONUS
    assert rewards == pytest.approx(np.full(len(mem), same))
    assert log.reward == pytest.approx(2 * same)


def test_a_crash_takes_the_reward_of_its_whole_sector() -> None:
    trainer = _sector_trainer()
    trainer.agent.act = lambda s, eps: 0  # type: ignore[method-assign]  # -0.15 rad, held
    log = trainer.episode(0)
    assert log.crashed
    n = len(trainer.agent.memory)
    assert n >= 1 and trainer.agent.memory.dones[n - 1] == 1.0
    # The crash ended the first sector: nothing in it earned anything.
    assert log.sectors == 0 and not trainer.agent.memory.rewards[:n].any()


def _constant_net(action: int) -> Mlp:
    """A network whose Q favours ``action`` everywhere, by far more than any margin."""
    net = Mlp.create([9, 4, N_ACTIONS], np.random.default_rng(0))
    for w in net.weights:
        w[:] = 0.0
    net.biases[-1][action] = 10.0
    return net


@pytest.mark.timeout(600)  # a Dask cluster starts, and the drives run twice
def test_validation_never_ships_a_network_that_crashes() -> None:
    trainer = _sector_trainer()
    crasher, keeper = _constant_net(0), _constant_net(NO_DELTA)  # 0: -0.15 rad, always
    trainer.state.candidates = [
        {"episode": 10, "average": 19.0},
        {"episode": 20, "average": 19.5},
    ]
    trainer.nets = [crasher, keeper]
    assert trainer.validate(seeds=(1,), laps=1, margins=(0.1, 0.2))
    # The keeper laps clean with both margins; 0.1 has no clean smaller margin below it,
    # so the model is 0.2: one step inside what survived.
    assert trainer.best is keeper and trainer.state.best_episode == 20
    assert trainer.state.best_margin == 0.2
    rows = {(r["episode"], r["margin"], r["clean"]) for r in trainer.state.validation}
    assert rows == {(10, 0.1, False), (10, 0.2, False), (20, 0.1, True), (20, 0.2, True)}
    assert 15.0 < trainer.state.best_average < 25.0  # one seed-track lap, WF5's pace
    serial = trainer.state.validation
    with connect(2) as client:  # the Dask workers carctl tune uses, on 127.0.0.1
        assert trainer.validate(seeds=(1,), laps=1, margins=(0.1, 0.2), client=client)
    assert trainer.state.validation == serial  # workers share the drives, not the result
    # Clean only at the edge (one margin, nothing smaller that survived): not shipped.
    trainer.best = None
    assert not trainer.validate(seeds=(1,), laps=1, margins=(0.1,))
    assert trainer.best is None
    with pytest.raises(ValueError, match="must increase"):
        trainer.validate(seeds=(1,), laps=1, margins=(0.2, 0.1))
