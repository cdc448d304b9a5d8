"""Imitation of WF5: scikit-learn's MLPRegressor from features to (steering, speed).

Trained with scikit-learn, shipped as plain arrays: the weights are copied into a
:class:`~carctl.pipeline.learned.mlp.Mlp` so the car needs neither scikit-learn nor pickle.
"""

from __future__ import annotations

import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from sklearn.neural_network import MLPRegressor

from carctl.config import Config
from carctl.learn.collect import SPEED_SCALE, plan_episodes, run_episode
from carctl.learn.episodes import make_pilot
from carctl.messages import FloatArray
from carctl.pipeline.learned.drivers import ImitationDriver, forget_models
from carctl.pipeline.learned.features import FeatureSpec
from carctl.pipeline.learned.mlp import Mlp, save_model
from carctl.sim.runner import SimSession
from carctl.sim.track import Track
from carctl.sim.world import World

IMITATION_FEATURES = FeatureSpec(
    n_ranges=41, fov_deg=240.0, window=2, range_clip=10.0, speed_scale=10.0
)
"""41 ranges 6 degrees apart over WF5's 240 degrees, and the speed."""


@dataclass
class ImitationConfig:
    episodes: int = 30
    dagger_rounds: int = 4
    dagger_episodes: int = 15
    duration: float = 25.0
    learner_share: float = 1.0
    hidden: tuple[int, ...] = (64, 64)
    alpha: float = 1e-3
    max_iter: int = 150
    heldout_share: float = 0.15
    eval_laps: int = 10
    seed: int = 0


def to_mlp(model: MLPRegressor) -> Mlp:
    """The fitted regressor's layers as a numpy network (ReLU hidden, identity output)."""
    if model.activation != "relu" or model.out_activation_ != "identity":
        raise ValueError("only ReLU networks with a linear output are supported")
    ws = [np.asarray(w, dtype=np.float64) for w in model.coefs_]
    bs = [np.asarray(b, dtype=np.float64) for b in model.intercepts_]
    return Mlp(ws, bs)


def fit(x: FloatArray, y: FloatArray, cfg: ImitationConfig) -> MLPRegressor:
    model = MLPRegressor(
        hidden_layer_sizes=cfg.hidden,
        activation="relu",
        alpha=cfg.alpha,
        batch_size=256,
        learning_rate_init=1e-3,
        max_iter=cfg.max_iter,
        early_stopping=True,
        n_iter_no_change=10,
        random_state=cfg.seed,
    )
    model.fit(x, y)
    return model


def mse(net: Mlp, x: FloatArray, y: FloatArray) -> list[float]:
    """Mean squared error per output, in the normalised units the model is trained on."""
    err = net.forward(x) - y
    return [float(v) for v in np.mean(err * err, axis=0)]


def closed_loop(
    track: Track, config: Config, model: Path, laps: int, seed: int = 0
) -> dict[str, Any]:
    """What ``carctl sim --headless --driver imitation`` does with this model."""
    forget_models()
    world = World(track, config, seed=seed)
    pilot = make_pilot(ImitationDriver(config.car, model), config, world)
    session = SimSession(world, pilot, laps, track_name=track.name, driver_name="imitation")
    while not session.done:
        session.step()
    laps_done = list(world.timer.laps)
    return {
        "track": track.name,
        "laps": [round(t, 3) for t in laps_done],
        "average_s": round(sum(laps_done) / len(laps_done), 3) if laps_done else None,
        "crashed": world.crash is not None,
        "ended": session.ended,
    }


def train_imitation(
    track: Track, config: Config, cfg: ImitationConfig, out: Path, log: TextIO = sys.stderr
) -> dict[str, Any]:
    """Collect, DAgger, fit, save ``out``.npz/.json; returns the metadata it saved."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    spec = IMITATION_FEATURES
    xs: list[FloatArray] = []
    ys: list[FloatArray] = []
    held: list[bool] = []
    net: Mlp | None = None
    rounds = [(cfg.episodes, 0.0)] + [(cfg.dagger_episodes, cfg.learner_share)] * cfg.dagger_rounds
    for r, (n, share) in enumerate(rounds):
        plan = plan_episodes(n, track, rng, cfg.duration, share if net is not None else 0.0)
        for ep in plan:
            x, y = run_episode(track, config, ep, spec, net)
            xs.append(x)
            ys.append(y)
            held.append(bool(rng.random() < cfg.heldout_share) and r == 0 and ep.s >= 0.0)
        x_train = np.vstack([x for x, h in zip(xs, held, strict=True) if not h])
        y_train = np.vstack([y for y, h in zip(ys, held, strict=True) if not h])
        model = fit(x_train, y_train, cfg)
        net = to_mlp(model)
        print(
            f"round {r}: {len(xs)} episodes, {x_train.shape[0]} training samples, "
            f"train MSE {mse(net, x_train, y_train)}, {time.perf_counter() - t0:.0f} s",
            file=log,
            flush=True,
        )
    assert net is not None
    x_held = np.vstack([x for x, h in zip(xs, held, strict=True) if h])
    y_held = np.vstack([y for y, h in zip(ys, held, strict=True) if h])
    x_train = np.vstack([x for x, h in zip(xs, held, strict=True) if not h])
    y_train = np.vstack([y for y, h in zip(ys, held, strict=True) if not h])
    meta: dict[str, Any] = {
        "kind": "imitation",
        "features": spec.to_json(),
        "outputs": ["steering", "speed"],
        "output_scale": [config.car.max_steering_angle, SPEED_SCALE],
        "trained_on": track.name,
        "config": asdict(cfg),
        "samples_train": int(x_train.shape[0]),
        "samples_heldout": int(x_held.shape[0]),
        "mse_train": mse(net, x_train, y_train),
        "mse_heldout": mse(net, x_held, y_held),
    }
    save_model(out, net, meta)
    meta["closed_loop"] = closed_loop(track, config, out, cfg.eval_laps)
    meta["train_seconds"] = round(time.perf_counter() - t0, 1)
    save_model(out, net, meta)
    print(
        f"held-out MSE {meta['mse_heldout']}, closed loop {meta['closed_loop']}",
        file=log,
        flush=True,
    )
    return meta
