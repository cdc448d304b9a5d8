"""A small ReLU network in numpy, and its safe file format (``.npz`` weights + ``.json``).

Driving needs only a forward pass of a few thousand multiply-adds, which numpy does in
microseconds; scikit-learn's ``predict`` validates its input on every call and costs more
than the network. Weights are stored as plain arrays (``allow_pickle=False``), never as a
pickle, so loading a model file cannot run code.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from carctl.messages import FloatArray


@dataclass
class Mlp:
    """Dense layers with ReLU between them and a linear output."""

    weights: list[FloatArray]
    biases: list[FloatArray]

    @classmethod
    def create(cls, sizes: list[int], rng: np.random.Generator) -> Mlp:
        """He-initialised layers for ``sizes`` = [inputs, hidden..., outputs]."""
        ws: list[FloatArray] = []
        bs: list[FloatArray] = []
        for n_in, n_out in itertools.pairwise(sizes):
            ws.append(rng.normal(0.0, np.sqrt(2.0 / n_in), (n_in, n_out)))
            bs.append(np.zeros(n_out))
        return cls(ws, bs)

    @property
    def sizes(self) -> list[int]:
        return [self.weights[0].shape[0]] + [w.shape[1] for w in self.weights]

    def forward(self, x: FloatArray) -> FloatArray:
        """Outputs for one input vector or a batch (rows)."""
        return self.activations(x)[-1]

    def activations(self, x: FloatArray) -> list[FloatArray]:
        """The input, every layer's output after its ReLU, and the linear output: what
        backpropagation needs, of which driving keeps only the last."""
        acts = [x]
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = acts[-1] @ w + b
            acts.append(np.maximum(h, 0.0) if i < last else h)
        return acts

    def copy(self) -> Mlp:
        return Mlp([w.copy() for w in self.weights], [b.copy() for b in self.biases])

    def params(self) -> list[FloatArray]:
        return [*self.weights, *self.biases]


class Optimizer(Protocol):
    def step(self, params: list[FloatArray], grads: list[FloatArray]) -> None: ...


@dataclass
class Adam:
    """Adam for the arrays of one :class:`Mlp` (Kingma & Ba), with gradient-norm clipping."""

    lr: float = 1e-3
    beta1: float = 0.9
    beta2: float = 0.999
    eps: float = 1e-8
    clip: float = 10.0
    t: int = 0
    m: list[FloatArray] = field(default_factory=list)
    v: list[FloatArray] = field(default_factory=list)

    def step(self, params: list[FloatArray], grads: list[FloatArray]) -> None:
        if not self.m:
            self.m = [np.zeros_like(p) for p in params]
            self.v = [np.zeros_like(p) for p in params]
        norm = float(np.sqrt(sum(float(np.sum(g * g)) for g in grads)))
        scale = self.clip / norm if norm > self.clip else 1.0
        self.t += 1
        c1 = 1.0 - self.beta1**self.t
        c2 = 1.0 - self.beta2**self.t
        for p, g, m, v in zip(params, grads, self.m, self.v, strict=True):
            g = g * scale
            m *= self.beta1
            m += (1.0 - self.beta1) * g
            v *= self.beta2
            v += (1.0 - self.beta2) * g * g
            p -= self.lr * (m / c1) / (np.sqrt(v / c2) + self.eps)


def huber_grad(err: FloatArray, delta: float = 1.0) -> FloatArray:
    """Derivative of the Huber loss: squared near zero, linear beyond ``delta``."""
    out: FloatArray = np.clip(err, -delta, delta)
    return out


def train_selected(
    net: Mlp, opt: Optimizer, x: FloatArray, actions: np.ndarray, targets: FloatArray
) -> float:
    """One gradient step on the outputs picked by ``actions`` only (the Q-learning update).

    Returns the mean Huber loss before the step.
    """
    acts = net.activations(x)
    last = len(net.weights) - 1
    rows = np.arange(x.shape[0])
    err = acts[-1][rows, actions] - targets
    absolute = np.abs(err)
    loss = float(np.mean(np.where(absolute < 1.0, 0.5 * err * err, absolute - 0.5)))
    delta = np.zeros_like(acts[-1])
    delta[rows, actions] = huber_grad(err) / x.shape[0]
    gw: list[FloatArray] = [np.empty(0)] * len(net.weights)
    gb: list[FloatArray] = [np.empty(0)] * len(net.weights)
    for i in range(last, -1, -1):
        gw[i] = acts[i].T @ delta
        gb[i] = delta.sum(axis=0)
        if i > 0:
            delta = (delta @ net.weights[i].T) * (acts[i] > 0.0)
    opt.step(net.params(), [*gw, *gb])
    return loss


def save_model(path: Path, net: Mlp, metadata: dict[str, Any]) -> tuple[Path, Path]:
    """Write ``path``.npz (weights) and ``path``.json (metadata: features, scaling, results)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f"w{i}": w for i, w in enumerate(net.weights)}
    arrays.update({f"b{i}": b for i, b in enumerate(net.biases)})
    npz = path.with_suffix(".npz")
    meta = path.with_suffix(".json")
    with npz.open("wb") as f:
        np.savez_compressed(f, **arrays)  # type: ignore[arg-type]
    meta.write_text(json.dumps({**metadata, "layers": net.sizes}, indent=2) + "\n")
    return npz, meta


def load_model(path: Path) -> tuple[Mlp, dict[str, Any]]:
    """Read a model written by :func:`save_model`; refuses pickled content."""
    meta: dict[str, Any] = json.loads(path.with_suffix(".json").read_text())
    with np.load(path.with_suffix(".npz"), allow_pickle=False) as data:
        n = len(meta["layers"]) - 1
        weights = [np.asarray(data[f"w{i}"], dtype=np.float64) for i in range(n)]
        biases = [np.asarray(data[f"b{i}"], dtype=np.float64) for i in range(n)]
    net = Mlp(weights, biases)
    if net.sizes != meta["layers"]:
        raise ValueError(f"{path}: weights {net.sizes} do not match metadata {meta['layers']}")
    return net, meta
