"""The Q-learning hybrid (docs/learning.md#q-learning-hybrid): a small network picks one of 6
(steering, speed) deltas that are added to WF5's output.

Design choices, and why:

* The network is numpy (:mod:`carctl.pipeline.learned.mlp`), not ``MLPRegressor.partial_fit``: a
  Q update must move only the output of the action taken, needs a frozen target copy
  (Double DQN) and a Huber loss, and driving needs a forward pass of microseconds. All
  of that is a few lines with our own backprop and awkward through scikit-learn.
* A decision holds for ``hold_scans`` scans (8: 0.2 s). Per scan (40 Hz) one delta has
  too little effect to be told apart from the noise of the Q estimates, and a sector takes
  ~90 scans, so its reward would have to travel back through ~90 discounted steps; with
  the hold it is ~11 steps, which a discount of 0.9 spans.
* One simulator process: Q-learning learns from every transition as it comes, so a second
  process would need a learner/actor split; the 2-core machine is shared and the whole
  curriculum fits the 30-minute budget in one process.

Reward per sector: R = ((T_ref - T + 1 - 0.05)^3 - 1) / 5 plus a clean-sector bonus; a
crash gives 0 and ends the episode, so crashing forfeits every later bonus.
"""

from __future__ import annotations

import copy
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, Protocol, TextIO

import numpy as np

from carctl.config import Config
from carctl.learn.episodes import GateClock, Reference, fast_stack, make_pilot, reference_run
from carctl.messages import FloatArray
from carctl.pipeline.learned.drivers import N_ACTIONS, NO_DELTA, FeatureBox, QlDriver
from carctl.pipeline.learned.features import FeatureSpec
from carctl.pipeline.learned.mlp import Adam, Mlp, save_model, train_selected
from carctl.pipeline.wf5 import Wf5Driver
from carctl.sim.runner import SimSession
from carctl.sim.track import Track
from carctl.sim.world import World
from carctl.stack.fast import SAFETY_TRIP, StackPilot

MARGIN = 0.05
"""The seed's 0.05 s: a sector only earns a positive reward when clearly faster than WF5."""
CLEAN_BONUS = 0.5
"""Added for every sector finished without a crash. Larger than any time reward a risky
delta can win in one sector, so the learner first learns to survive; the seed's cubic
reward then ranks the survivors by time."""
QL_FEATURES = FeatureSpec(
    n_ranges=8,
    fov_deg=180.0,
    window=4,
    range_clip=10.0,
    speed_scale=10.0,
    angles_deg=(-90.0, -45.0, -20.0, -3.0, 3.0, 20.0, 45.0, 90.0),
)
"""8 ranges and the speed: 9 inputs. Two beams 3 degrees either side of the axis see the
length of the straight ahead (10 m, the sensor's range, on a straight; the corner's outer
wall in a braking zone); 20 and 45 degrees see the bend coming; 90 degrees the car's place
between the walls. With the seed's even spread over 140 degrees the most central beams are
10 degrees off the axis and read 4 m everywhere on the seed track, so the learner could not
tell where WF5 brakes too early; a hand rule of "+1 m/s while 3 degrees read > 7 m" on these
features already laps 0.2 s faster than WF5 (README "Learning"). ``fov_deg`` is unused
when the angles are placed."""
HIDDEN = (64, 32)
MARGINS = (0.0, 0.02, 0.05)
"""Greedy margins tried at each evaluation (see :meth:`QlDriver.greedy`)."""
KEEP = 3
"""Networks kept from the evaluations during training for the validation at the end."""
VALIDATION_SEEDS = (1, 2, 3, 5, 6, 7)
"""The training seeds and three more. Seed 4 is the evaluation seed during training; 0, 8
and 9 and those from 20 on are never driven in training, so a test on them shows how the
model does on runs it was not chosen on."""
VALIDATION_MARGINS = (0.05, 0.1, 0.15, 0.2)
"""Margins tried in the validation, in increasing order: a larger margin trades a little of
the gain for fewer deltas taken on a noisy estimate. The model is the fastest margin whose
next smaller one also lapped every validation seed: one step inside what survived, because
a margin at the edge of the clean ones is one that crashes on runs it was not validated on
(the first model's fastest clean margin, 0.1, survived 100 validation laps and crashed in
2 of 40 test laps; 0.15 crashed in none)."""


def sector_reward(t_ref: float, t: float) -> float:
    """The seed's reward for a sector driven in ``t`` seconds where WF5 needed ``t_ref``."""
    return ((t_ref - t + 1.0 - MARGIN) ** 3 - 1.0) / 5.0


class ReplayMemory:
    """A ring buffer of transitions (s, a, r, s', done) with uniform sampling."""

    def __init__(self, capacity: int, state_size: int) -> None:
        self.capacity = capacity
        self.states = np.zeros((capacity, state_size))
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.rewards = np.zeros(capacity)
        self.next_states = np.zeros((capacity, state_size))
        self.dones = np.zeros(capacity)
        self.size = 0
        self.head = 0

    def __len__(self) -> int:
        return self.size

    def push(self, s: FloatArray, a: int, r: float, s2: FloatArray, done: bool) -> None:
        i = self.head
        self.states[i], self.actions[i], self.rewards[i] = s, a, r
        self.next_states[i], self.dones[i] = s2, float(done)
        self.head = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(
        self, n: int, rng: np.random.Generator
    ) -> tuple[FloatArray, np.ndarray, FloatArray, FloatArray, FloatArray]:
        idx = rng.integers(0, self.size, n)
        return (
            self.states[idx],
            self.actions[idx],
            self.rewards[idx],
            self.next_states[idx],
            self.dones[idx],
        )

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "mem_s": self.states[: self.size],
            "mem_a": self.actions[: self.size],
            "mem_r": self.rewards[: self.size],
            "mem_s2": self.next_states[: self.size],
            "mem_d": self.dones[: self.size],
        }

    def restore(self, data: dict[str, np.ndarray], head: int) -> None:
        n = data["mem_a"].shape[0]
        self.states[:n], self.actions[:n], self.rewards[:n] = (
            data["mem_s"],
            data["mem_a"],
            data["mem_r"],
        )
        self.next_states[:n], self.dones[:n] = data["mem_s2"], data["mem_d"]
        self.size, self.head = n, head


@dataclass
class AgentConfig:
    gamma: float = 0.9
    lr: float = 3e-4
    batch: int = 64
    capacity: int = 100_000
    warmup: int = 300
    target_sync: int = 300
    updates_per_decision: int = 4
    prior: float = 0.5
    margin: float = 0.0
    seed: int = 0


class SeenRange:
    """The least and greatest value of every feature the learner decided on: the box
    outside which the driver leaves the decision to WF5 (:class:`FeatureBox`)."""

    def __init__(self, size: int) -> None:
        self.low = np.full(size, np.inf)
        self.high = np.full(size, -np.inf)
        self.count = 0

    def add(self, s: FloatArray) -> None:
        np.minimum(self.low, s, out=self.low)
        np.maximum(self.high, s, out=self.high)
        self.count += 1

    def box(self) -> FeatureBox:
        return FeatureBox(tuple(self.low.tolist()), tuple(self.high.tolist()))

    def to_json(self) -> dict[str, Any] | None:
        if not self.count:
            return None
        return {"low": self.low.tolist(), "high": self.high.tolist(), "count": self.count}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SeenRange:
        seen = cls(len(data["low"]))
        seen.low[:] = data["low"]
        seen.high[:] = data["high"]
        seen.count = int(data["count"])
        return seen


def observed_box(
    track: Track, config: Config, net: Mlp, meta: dict[str, Any], seeds: tuple[int, ...], laps: int
) -> FeatureBox:
    """The features a model meets in greedy laps on its training track and seeds: the
    training range of a model saved before ranges were recorded."""
    seen = SeenRange(FeatureSpec.from_json(meta["features"]).size)
    for seed in seeds:
        driver = QlDriver(config.car, net=net, meta={**meta, "feature_ranges": None})

        def policy(s: FloatArray, greedy: Callable[[FloatArray], int] = driver.greedy) -> int:
            seen.add(s)
            return greedy(s)

        driver.policy = policy
        world = World(track, config, seed=seed)
        fast_stack(driver, config, world).run(laps, track_name=track.name, stop_on_trip=True)
    return seen.box()


class Agent:
    """Double DQN: ε-greedy actions from the online net, targets from a frozen copy.

    The greedy part of the behaviour keeps WF5's output unless a delta beats it by
    ``margin`` (as the shipped driver does), so training visits the states the driver will
    see (0 by default: plain ε-greedy).
    """

    def __init__(self, state_size: int, n_actions: int, cfg: AgentConfig) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(cfg.seed)
        self.online = Mlp.create([state_size, *HIDDEN, n_actions], self.rng)
        # Start as WF5: a random network's favourite action would crash in every episode and
        # teach nothing; a small output layer with a head start for "no delta" means the
        # agent explores around the base driver and learns where a delta pays.
        self.online.weights[-1] *= 0.1
        self.online.biases[-1][NO_DELTA] = cfg.prior
        self.target = self.online.copy()
        self.opt = Adam(lr=cfg.lr)
        self.memory = ReplayMemory(cfg.capacity, state_size)
        self.updates = 0
        self.last_loss = math.nan

    def act(self, s: FloatArray, epsilon: float) -> int:
        if self.rng.random() < epsilon:
            return int(self.rng.integers(0, self.online.sizes[-1]))
        q = self.online.forward(s)
        best = int(np.argmax(q))
        return best if q[best] - q[NO_DELTA] > self.cfg.margin else NO_DELTA

    def remember(self, s: FloatArray, a: int, r: float, s2: FloatArray, done: bool) -> None:
        self.memory.push(s, a, r, s2, done)

    def learn(self) -> None:
        """One minibatch update once the memory holds ``warmup`` transitions."""
        cfg = self.cfg
        if len(self.memory) < max(cfg.warmup, cfg.batch):
            return
        s, a, r, s2, d = self.memory.sample(cfg.batch, self.rng)
        best = np.argmax(self.online.forward(s2), axis=1)
        q2 = self.target.forward(s2)[np.arange(cfg.batch), best]
        y = r + cfg.gamma * (1.0 - d) * q2
        self.last_loss = train_selected(self.online, self.opt, s, a, y)
        self.updates += 1
        if self.updates % cfg.target_sync == 0:
            self.target = self.online.copy()


class Phase(StrEnum):
    """The curriculum's stages: single sectors from WF5's snapshots, then a lap, then three."""

    SECTOR = "sector"
    LAP = "lap"
    THREE_LAPS = "3laps"


@dataclass
class Curriculum:
    """The seed's order: single sectors, then whole laps, then three laps."""

    sector_episodes: int = 1500
    lap_episodes: int = 500
    three_lap_episodes: int = 50
    sectors_per_episode: int = 2
    eps_start: float = 0.05
    eps_end: float = 0.01

    @property
    def total(self) -> int:
        return self.sector_episodes + self.lap_episodes + self.three_lap_episodes

    def phase(self, episode: int) -> Phase:
        if episode < self.sector_episodes:
            return Phase.SECTOR
        if episode < self.sector_episodes + self.lap_episodes:
            return Phase.LAP
        return Phase.THREE_LAPS

    def epsilon(self, episode: int) -> float:
        """Linear decay over the sector and lap phases, then the floor."""
        span = max(1, self.sector_episodes + self.lap_episodes)
        k = min(1.0, episode / span)
        return self.eps_start + (self.eps_end - self.eps_start) * k


@dataclass
class EpisodeLog:
    episode: int
    phase: str
    reward: float
    sectors: int
    crashed: bool
    epsilon: float


@dataclass
class EvalResult:
    laps: list[float]
    crashed: bool
    ended: str

    @property
    def average(self) -> float:
        return sum(self.laps) / len(self.laps) if self.laps else math.inf


@dataclass
class TrainState:
    episode: int = 0
    history: list[EpisodeLog] = field(default_factory=list)
    evals: list[dict[str, Any]] = field(default_factory=list)
    best_average: float = math.inf
    best_episode: int = -1
    best_margin: float = 0.0
    wall_s: float = 0.0
    candidates: list[dict[str, Any]] = field(default_factory=list)
    """Episode and evaluation average of each kept network (``Trainer.nets``, same order)."""
    validation: list[dict[str, Any]] = field(default_factory=list)


def meta_for(hold: int, extra: dict[str, Any] | None = None, margin: float = 0.0) -> dict[str, Any]:
    """Everything a driver needs besides the weights: features, actions, hold, base driver."""
    return {
        "kind": "ql",
        "base": "wf5",
        "features": QL_FEATURES.to_json(),
        "hold_scans": hold,
        "margin": margin,
        "actions": "index = steering_index * 2 + speed_index",
        "steer_deltas": [-0.15, 0.0, 0.15],
        "speed_deltas": [0.0, 1.0],
        **(extra or {}),
    }


class DriveClient(Protocol):
    """What validation needs of a Dask ``distributed.Client`` (the command line makes one)."""

    def map(self, func: Callable[..., Any], *iterables: Any, **kwargs: Any) -> list[Any]: ...

    def gather(self, futures: Any) -> Any: ...


@dataclass(frozen=True)
class _Start:
    """An episode's starting point: the run (its world is ``session.world``), its pilot as
    the stack it is, the gates, and how many sectors."""

    pilot: StackPilot
    clock: GateClock
    session: SimSession
    base: Wf5Driver
    sectors: int


@dataclass(frozen=True)
class TrainerOptions:
    """How the trainer drives: decisions held for ``hold`` scans, WF5 references of
    ``ref_laps`` laps on ``train_seeds``, an evaluation of ``eval_laps`` laps on
    ``eval_seed`` every ``eval_every`` episodes."""

    hold: int = 8
    train_seeds: tuple[int, ...] = (1, 2, 3)
    eval_seed: int = 4
    eval_laps: int = 5
    eval_every: int = 50
    ref_laps: int = 3


class Trainer:
    """Runs the curriculum on the simulator, with checkpoints to resume from."""

    def __init__(
        self,
        track: Track | Sequence[Track],
        config: Config,
        curriculum: Curriculum,
        agent_cfg: AgentConfig,
        options: TrainerOptions | None = None,
        out: TextIO | None = None,
    ) -> None:
        opts = options or TrainerOptions()
        self.tracks = [track] if isinstance(track, Track) else list(track)
        if not self.tracks:
            raise ValueError("a trainer needs at least one track")
        self.track = self.tracks[0]
        self.config = config
        self.curriculum = curriculum
        self.agent = Agent(QL_FEATURES.size, N_ACTIONS, agent_cfg)
        self.hold = opts.hold
        self.train_seeds = opts.train_seeds
        self.eval_seed = opts.eval_seed
        self.eval_laps = opts.eval_laps
        self.eval_every = opts.eval_every
        self.ref_laps = opts.ref_laps
        self.out = sys.stderr if out is None else out  # the stream of now, not of import
        self.state = TrainState()
        self.best: Mlp | None = None
        self.nets: list[Mlp] = []
        self.refs: dict[tuple[int, int], Reference] = {}  # (track index, seed)
        self.seen = SeenRange(QL_FEATURES.size)

    # -- references -------------------------------------------------------------------
    def references(self) -> None:
        """WF5's runs (3 laps) on the training seeds: sector times and starting snapshots."""
        for ti, track in enumerate(self.tracks):
            for seed in self.train_seeds:
                if (ti, seed) not in self.refs:
                    driver = Wf5Driver(self.config.car)
                    self.refs[(ti, seed)] = reference_run(
                        track, self.config, driver, seed, self.ref_laps
                    )

    # -- episodes ---------------------------------------------------------------------
    def _driver(self, policy: Callable[[FloatArray], int], base: Wf5Driver | None) -> QlDriver:
        ql = QlDriver(
            self.config.car, net=self.agent.online, meta=meta_for(self.hold), policy=policy
        )
        if base is not None:
            ql.base = base
        return ql

    def episode(self, episode: int) -> EpisodeLog:
        """One training episode of the phase ``episode`` falls in."""
        cur = self.curriculum
        phase = cur.phase(episode)
        eps = cur.epsilon(episode)
        agent = self.agent
        rng = agent.rng
        # One track draws nothing for it: single-track runs replay as they always did.
        ti = int(rng.integers(0, len(self.tracks))) if len(self.tracks) > 1 else 0
        ref = self.refs[(ti, self.train_seeds[int(rng.integers(0, len(self.train_seeds)))])]
        begin = self._start(phase, ti, ref)
        pilot, clock, session = begin.pilot, begin.clock, begin.session
        world = session.world
        base, n_sectors = begin.base, begin.sectors
        total = 0.0
        prev: tuple[FloatArray, int] | None = None
        # Transitions of the sector being driven: every decision in it earns that sector's
        # reward, as in the seed, once the sector is over (or 0 if it ends in a crash).
        # A reward only at the sector's end would reach its first decision discounted
        # 0.9^11 and drown in the noise of the bootstrapped values.
        sector: list[tuple[FloatArray, int, FloatArray]] = []

        def decide(s: FloatArray) -> int:
            nonlocal prev
            self.seen.add(s)
            if prev is not None:
                sector.append((prev[0], prev[1], s))
                for _ in range(agent.cfg.updates_per_decision):
                    agent.learn()
            a = agent.act(s, eps)
            prev = (s, a)
            return a

        def settle(r: float) -> None:
            for s0, a0, s1 in sector:
                agent.remember(s0, a0, r, s1, False)
            sector.clear()

        ql = self._driver(decide, base)
        pilot.core.store.update({"general.driver": "ql"}, "learn")
        pilot.core.stepper.use(ql)
        start = len(clock.times)  # crossings already made before the learner drove
        first = max(0, start - 1)  # the first sector the learner drives from its start
        session.referee.laps = 10_000  # the episode ends after its sectors, not by laps
        session.referee.cap = world.time + 8.0 * n_sectors + 10.0
        done_sectors = 0
        trips = pilot.trips  # a trip of the car's supervisor fails the episode too
        trips_before = trips.count
        while not session.done and done_sectors < n_sectors and trips.count == trips_before:
            session.step()
            k = len(clock.times) - 1  # the sector that ends if a gate is crossed now
            if clock.update(world) and k >= first and k >= 0 and len(clock.times) >= 2:
                t = clock.times[-1] - clock.times[-2]
                r = sector_reward(ref.sector_time(k % (len(ref.times) - 1)), t) + CLEAN_BONUS
                settle(r)
                total += r
                done_sectors += 1
        crashed = done_sectors < n_sectors
        if crashed:
            settle(0.0)
            if prev is not None:
                agent.remember(prev[0], prev[1], 0.0, prev[0], True)
            agent.learn()
        # A clean episode ends at a gate; the decision then under way belongs to a sector
        # that was never driven, so it is not stored (its reward is unknown).
        return EpisodeLog(episode, phase, total, done_sectors, crashed, eps)

    def _start(self, phase: Phase, ti: int, ref: Reference) -> _Start:
        """Where an episode begins: a sector episode from one of WF5's snapshots (the car
        at speed at a gate), a lap episode from the grid."""
        cur = self.curriculum
        if phase == Phase.SECTOR:
            snap = ref.snapshots[int(self.agent.rng.integers(0, len(ref.snapshots)))]
            session, clock = copy.deepcopy((snap.session, snap.clock))
            pilot = session.pilot
            assert isinstance(pilot, StackPilot)
            base = pilot.core.driver
            assert isinstance(base, Wf5Driver)
            n_sectors = min(cur.sectors_per_episode, len(ref.times) - 1 - snap.index)
            return _Start(pilot, clock, session, base, n_sectors)
        track = self.tracks[ti]
        world = World(track, self.config, seed=ref.seed)
        base = Wf5Driver(self.config.car)
        pilot = make_pilot(base, self.config, world)
        clock = GateClock(track.gates())
        n_sectors = len(clock.gates) * (1 if phase == Phase.LAP else 3)
        session = SimSession(world, pilot, 1, track_name=track.name, driver_name="ql")
        return _Start(pilot, clock, session, base, n_sectors)

    def meta(self, margin: float) -> dict[str, Any]:
        """The model file's meta as it would be saved now: with the feature box seen so far,
        so evaluation and validation drive what would be shipped (OOD fallback included)."""
        extra = {"feature_ranges": self.seen.box().to_json()} if self.seen.count else None
        return meta_for(self.hold, extra, margin=margin)

    def evaluate(self, net: Mlp, seed: int, laps: int, margin: float = 0.0) -> EvalResult:
        """Greedy laps from the start on ``seed`` on every training track (what ``--driver
        ql`` would do), one after the other; the first crash or trip ends it."""
        meta = self.meta(margin)
        out = EvalResult([], False, "laps")
        for track in self.tracks:
            res = evaluate_ql(track, self.config, net, meta, seed, laps)
            out.laps += res.laps
            if res.crashed or len(res.laps) < laps:
                return EvalResult(out.laps, res.crashed, res.ended)
        return out

    # -- the loop ---------------------------------------------------------------------
    def train(
        self,
        checkpoint: Path | None = None,
        every: int = 50,
        max_minutes: float | None = None,
    ) -> TrainState:
        t0 = time.perf_counter() - self.state.wall_s
        self.references()
        base = reference_run(
            self.track,
            self.config,
            Wf5Driver(self.config.car),
            self.eval_seed,
            self.eval_laps,
            snapshots=False,
        )
        laps = [b - a for a, b in zip(base.times[::9], base.times[9::9], strict=False)]
        print(f"WF5 on the evaluation seed: laps {[round(x, 2) for x in laps]}", file=self.out)
        cur = self.curriculum
        st = self.state
        while st.episode < cur.total:
            log = self.episode(st.episode)
            st.history.append(log)
            st.episode += 1
            st.wall_s = time.perf_counter() - t0
            if st.episode % 10 == 0 or st.episode == cur.total:
                recent = st.history[-10:]
                mean = sum(h.reward for h in recent) / len(recent)
                crashes = sum(h.crashed for h in recent)
                print(
                    f"episode {st.episode}/{cur.total} [{log.phase}] eps {log.epsilon:.3f} "
                    f"reward(last10) {mean:+.3f} crashes {crashes}/10 "
                    f"memory {len(self.agent.memory)} loss {self.agent.last_loss:.4f} "
                    f"{st.wall_s / 60:.1f} min",
                    file=self.out,
                    flush=True,
                )
            due = st.episode == cur.sector_episodes or (
                st.episode > cur.sector_episodes and st.episode % self.eval_every == 0
            )
            if due or st.episode == cur.total:
                self._eval_and_keep()
            if checkpoint is not None and (st.episode % every == 0 or st.episode == cur.total):
                save_checkpoint(checkpoint, self)
            if max_minutes is not None and st.wall_s >= max_minutes * 60.0:
                print(f"time budget of {max_minutes} min reached", file=self.out, flush=True)
                if checkpoint is not None:
                    save_checkpoint(checkpoint, self)
                break
        return st

    def _eval_and_keep(self) -> None:
        """Greedy laps on the evaluation seed; the network joins the candidates for the
        validation when its fastest clean margin ranks among the ``KEEP`` best so far."""
        st = self.state
        fastest = math.inf
        for margin in MARGINS:
            res = self.evaluate(self.agent.online, self.eval_seed, self.eval_laps, margin)
            st.evals.append(
                {"episode": st.episode, "margin": margin, "laps": res.laps, "crashed": res.crashed}
            )
            if len(res.laps) == self.eval_laps * len(self.tracks) and not res.crashed:
                fastest = min(fastest, res.average)
            print(
                f"eval after episode {st.episode} (margin {margin}): "
                f"laps {[round(x, 2) for x in res.laps]} {'crash' if res.crashed else res.ended}",
                file=self.out,
                flush=True,
            )
        if math.isfinite(fastest):
            ranked = sorted(
                [
                    *zip(st.candidates, self.nets, strict=True),
                    ({"episode": st.episode, "average": fastest}, self.agent.online.copy()),
                ],
                key=lambda c: float(c[0]["average"]),
            )[:KEEP]
            st.candidates = [c for c, _ in ranked]
            self.nets = [n for _, n in ranked]

    def validate(
        self,
        seeds: tuple[int, ...] = VALIDATION_SEEDS,
        laps: int = 10,
        margins: tuple[float, ...] = VALIDATION_MARGINS,
        client: DriveClient | None = None,
    ) -> bool:
        """Drive every kept network with every margin ``laps`` laps on each of ``seeds``.
        The model is the fastest (network, margin) that laps all of them without a crash
        and whose next smaller margin did too (see ``VALIDATION_MARGINS``); False if none
        does: a model that crashes is never shipped. ``margins`` must increase. With a Dask
        ``client`` its workers (the ones ``carctl tune`` uses) share the drives, one task per
        (network, margin); each drive is deterministic, so the choice does not depend on it.
        Every training track is driven, each on every seed."""
        if list(margins) != sorted(margins):
            raise ValueError(f"validation margins must increase: {margins}")
        st = self.state
        pairs = [(i, margin) for i in range(len(self.nets)) for margin in margins]
        jobs = [
            (tuple(self.tracks), self.config, self.nets[i], self.meta(margin))
            for i, margin in pairs
        ]
        if client is not None and jobs:
            futures = client.map(_validate_one, jobs, seeds=seeds, laps=laps, pure=False)
            results: list[list[float]] = client.gather(futures)
        else:
            results = [_validate_one(job, seeds, laps) for job in jobs]
        expected = len(self.tracks) * len(seeds)  # one average per (track, seed)
        st.validation = []
        best = math.inf
        spare: dict[int, bool] = {}  # network -> did its previous (smaller) margin lap clean
        for (i, margin), averages in zip(pairs, results, strict=True):
            episode = int(st.candidates[i]["episode"])
            clean = len(averages) == expected
            mean = sum(averages) / len(averages) if clean else math.inf
            headroom = spare.get(i, False)
            spare[i] = clean
            st.validation.append(
                {
                    "episode": episode,
                    "margin": margin,
                    "averages": averages,
                    "clean": clean,
                    "headroom": headroom,
                }
            )
            where = f"seeds {list(seeds)} on {len(self.tracks)} track(s)"
            verdict = f"{mean:.3f} s over {where}" if clean else "crash"
            if clean and not headroom:
                verdict += " (no clean smaller margin: not a candidate)"
            print(
                f"validation: episode {episode} margin {margin}: {verdict}",
                file=self.out,
                flush=True,
            )
            if clean and headroom and mean < best:
                best = mean
                self.best = self.nets[i]
                st.best_average, st.best_episode, st.best_margin = mean, episode, margin
        return math.isfinite(best)

    def save_best(self, path: Path, validation_minutes: float = 0.0) -> None:
        if self.best is None:
            raise RuntimeError("no network passed the validation: nothing worth shipping")
        st = self.state
        extra = {
            "trained_on": ", ".join(t.name for t in self.tracks),
            "episodes": st.episode,
            "best_episode": st.best_episode,
            "validation_average_lap_s": round(st.best_average, 3),
            "validation": st.validation,
            "train_minutes": round(st.wall_s / 60.0, 2),
            "validation_minutes": round(validation_minutes, 2),
            "curriculum": asdict(self.curriculum),
            "agent": asdict(self.agent.cfg),
        }
        if self.seen.count:
            extra["feature_ranges"] = self.seen.box().to_json()
        save_model(path, self.best, meta_for(self.hold, extra, st.best_margin))


def _validate_one(
    job: tuple[tuple[Track, ...], Config, Mlp, dict[str, Any]], seeds: tuple[int, ...], laps: int
) -> list[float]:
    """Average laps of one (network, margin) on each track and seed, stopping at the first
    crash or trip: one disqualifies, so the rest need not be driven."""
    tracks, config, net, meta = job
    averages: list[float] = []
    for track in tracks:
        for seed in seeds:
            res = evaluate_ql(track, config, net, meta, seed, laps)
            if res.crashed or len(res.laps) < laps:
                return averages
            averages.append(res.average)
    return averages


def evaluate_ql(
    track: Track, config: Config, net: Mlp, meta: dict[str, Any], seed: int, laps: int
) -> EvalResult:
    """Greedy QL hybrid laps from the start line on one seed."""
    world = World(track, config, seed=seed)
    stack = fast_stack(QlDriver(config.car, net=net, meta=meta), config, world)
    res = stack.run(laps, track_name=track.name, stop_on_trip=True)
    failed = res.crashes > 0 or res.ended == SAFETY_TRIP  # the car's e-stop would stop it
    return EvalResult(list(res.laps), failed, res.ended)


# -- checkpoints ----------------------------------------------------------------------
def _net_arrays(prefix: str, net: Mlp) -> dict[str, np.ndarray]:
    out = {f"{prefix}w{i}": w for i, w in enumerate(net.weights)}
    out.update({f"{prefix}b{i}": b for i, b in enumerate(net.biases)})
    return out


def _net_from(prefix: str, data: dict[str, np.ndarray], n: int) -> Mlp:
    return Mlp([data[f"{prefix}w{i}"] for i in range(n)], [data[f"{prefix}b{i}"] for i in range(n)])


def save_checkpoint(path: Path, trainer: Trainer) -> None:
    """Everything needed to resume: networks, optimiser, memory, counters, RNG, history."""
    path.mkdir(parents=True, exist_ok=True)
    agent = trainer.agent
    arrays = {**_net_arrays("on_", agent.online), **_net_arrays("tg_", agent.target)}
    if trainer.best is not None:
        arrays.update(_net_arrays("best_", trainer.best))
    for i, net in enumerate(trainer.nets):
        arrays.update(_net_arrays(f"cand{i}_", net))
    for i, (m, v) in enumerate(zip(agent.opt.m, agent.opt.v, strict=True)):
        arrays[f"adam_m{i}"], arrays[f"adam_v{i}"] = m, v
    arrays.update(agent.memory.arrays())
    tmp = path / "state.npz.tmp"
    with tmp.open("wb") as f:
        np.savez(f, **arrays)  # type: ignore[arg-type]
    tmp.replace(path / "state.npz")
    st = trainer.state
    info = {
        "episode": st.episode,
        "history": [asdict(h) for h in st.history],
        "evals": st.evals,
        "best_average": st.best_average if math.isfinite(st.best_average) else None,
        "best_episode": st.best_episode,
        "best_margin": st.best_margin,
        "wall_s": st.wall_s,
        "candidates": st.candidates,
        "validation": st.validation,
        "updates": agent.updates,
        "adam_t": agent.opt.t,
        "adam_n": len(agent.opt.m),
        "memory_head": agent.memory.head,
        "rng": agent.rng.bit_generator.state,
        "curriculum": asdict(trainer.curriculum),
        "agent": asdict(agent.cfg),
        "hold": trainer.hold,
        "seen": trainer.seen.to_json(),
    }
    tmp_json = path / "state.json.tmp"
    tmp_json.write_text(json.dumps(info))
    tmp_json.replace(path / "state.json")


def load_checkpoint(path: Path, trainer: Trainer) -> None:
    """Continue where :func:`save_checkpoint` left off."""
    info = json.loads((path / "state.json").read_text())
    n = len(HIDDEN) + 1
    with np.load(path / "state.npz", allow_pickle=False) as npz:
        data = {k: np.asarray(npz[k]) for k in npz.files}
    agent = trainer.agent
    agent.online = _net_from("on_", data, n)
    agent.target = _net_from("tg_", data, n)
    if "best_w0" in data:
        trainer.best = _net_from("best_", data, n)
    candidates = list(info.get("candidates", []))
    trainer.nets = [_net_from(f"cand{i}_", data, n) for i in range(len(candidates))]
    agent.opt.m = [data[f"adam_m{i}"] for i in range(info["adam_n"])]
    agent.opt.v = [data[f"adam_v{i}"] for i in range(info["adam_n"])]
    agent.opt.t = int(info["adam_t"])
    agent.memory.restore(data, int(info["memory_head"]))
    agent.updates = int(info["updates"])
    agent.rng.bit_generator.state = info["rng"]
    trainer.hold = int(info["hold"])
    if info.get("seen"):
        trainer.seen = SeenRange.from_json(info["seen"])
    best = info["best_average"]
    trainer.state = TrainState(
        episode=int(info["episode"]),
        history=[EpisodeLog(**h) for h in info["history"]],
        evals=list(info["evals"]),
        best_average=math.inf if best is None else float(best),
        best_episode=int(info["best_episode"]),
        best_margin=float(info["best_margin"]),
        wall_s=float(info["wall_s"]),
        candidates=candidates,
        validation=list(info.get("validation", [])),
    )
