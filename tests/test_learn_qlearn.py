"""Q-learning pieces: the seed's reward, action decoding, replay memory, the update."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from carctl.learn.drivers import N_ACTIONS, NO_DELTA, decode_action
from carctl.learn.mlp import Mlp, train_selected
from carctl.learn.qlearn import (
    CLEAN_BONUS,
    Agent,
    AgentConfig,
    Curriculum,
    ReplayMemory,
    sector_reward,
)
from carctl.messages import FloatArray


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
