"""The learned drivers as the registry knows them: ``imitation`` and ``ql``.

Both load their weights once per process from ``carctl/pipeline/learned/models`` (or a given file)
and then cost one feature extraction and one small forward pass per scan.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from carctl.config import CarConfig
from carctl.messages import DriveRequest, FloatArray, Scan, SpeedAdjust, SpeedLimit
from carctl.params import LiveParams
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.learned.features import FeatureSpec, extract
from carctl.pipeline.learned.mlp import Mlp, load_model
from carctl.pipeline.wf5 import TURN_GRIP, Wf5Driver, steering_bound

MODELS = Path(__file__).resolve().parent / "models"
IMITATION_MODEL = MODELS / "imitation"
QL_MODEL = MODELS / "ql"

STEER_DELTAS = (-0.15, 0.0, 0.15)
"""Steering added to WF5's, rad (docs/learning.md#q-learning-hybrid)."""
SPEED_DELTAS = (0.0, 1.0)
"""Speed added to WF5's, m/s."""
N_ACTIONS = len(STEER_DELTAS) * len(SPEED_DELTAS)
NO_DELTA = 2
"""The action that adds nothing to WF5 (steering 0, speed 0)."""

Policy = Callable[[FloatArray], int]


def decode_action(action: int) -> tuple[float, float]:
    """Action index 0..5 -> (steering delta, speed delta); speed varies fastest."""
    if not 0 <= action < N_ACTIONS:
        raise ValueError(f"action {action} outside 0..{N_ACTIONS - 1}")
    return STEER_DELTAS[action // len(SPEED_DELTAS)], SPEED_DELTAS[action % len(SPEED_DELTAS)]


@lru_cache(maxsize=8)
def _cached(path: str) -> tuple[Mlp, dict[str, Any]]:
    return load_model(Path(path))


def forget_models() -> None:
    """Drop the cached models, e.g. after training wrote a new file at the same path."""
    _cached.cache_clear()


def shipped(path: Path) -> tuple[Mlp, dict[str, Any]]:
    """A model file, read once per process (drivers are re-created on every switch)."""
    return _cached(str(path.resolve()))


class ImitationDriver:
    """An MLP trained on WF5's outputs: features -> (steering, speed), nothing else."""

    name = "imitation"

    def __init__(self, car: CarConfig, model: Path | None = None) -> None:
        self._car = car
        self.net, self.meta = shipped(model or IMITATION_MODEL)
        self.spec = FeatureSpec.from_json(self.meta["features"])
        self._scale = np.asarray(self.meta["output_scale"], dtype=np.float64)

    def reset(self) -> None:
        """Stateless: nothing to forget."""

    def step(self, scan: Scan, params: LiveParams, state: VehicleEstimate) -> DriveRequest:
        out = self.net.forward(extract(scan, state.speed, self.spec)) * self._scale
        limit = self._car.max_steering_angle
        steering = max(-limit, min(limit, float(out[0])))
        top = params.wall_following.max_speed
        speed = max(0.0, min(top, float(out[1])))
        return DriveRequest(
            speed, steering, scan.stamp, speed, SpeedLimit.LEARNED, {"raw": out.tolist()}
        )


@dataclass(frozen=True)
class FeatureBox:
    """The range of every feature seen in training, widened by ``slack`` (features are
    scaled to about 0..1): outside it a learned correction is an extrapolation."""

    low: tuple[float, ...]
    high: tuple[float, ...]
    slack: float = 0.02

    def holds(self, features: FloatArray) -> bool:
        lo = np.asarray(self.low) - self.slack
        hi = np.asarray(self.high) + self.slack
        return bool(np.all((features >= lo) & (features <= hi)))

    def to_json(self) -> dict[str, Any]:
        return {"low": list(self.low), "high": list(self.high), "slack": self.slack}

    @classmethod
    def from_meta(cls, meta: dict[str, Any]) -> FeatureBox | None:
        """The model's ``feature_ranges``, or None for a model saved without them."""
        data = meta.get("feature_ranges")
        if not data:
            return None
        return cls(
            tuple(float(x) for x in data["low"]),
            tuple(float(x) for x in data["high"]),
            float(data.get("slack", 0.02)),
        )

    @classmethod
    def of(cls, features: FloatArray, slack: float = 0.02) -> FeatureBox:
        """The box of an (N, size) array of features."""
        f = np.asarray(features, dtype=np.float64)
        return cls(tuple(f.min(axis=0).tolist()), tuple(f.max(axis=0).tolist()), slack)


UNCORRECTED = frozenset({SpeedLimit.NO_WALLS, SpeedLimit.RECOVERY, SpeedLimit.STUCK})
"""WF5 requests that go out as they are: a stop with no walls to follow, a back-off whose
path WF5 checked clear at its own speed and steering, and the stand after the back-offs
gave up (+1 m/s there would drive the car into the block)."""

SHIELDED_LIMITS = frozenset(
    {
        SpeedLimit.STEERING,
        SpeedLimit.FREE_DISTANCE,
        SpeedLimit.EMERGENCY,
        SpeedLimit.OBSTACLE,
    }
)
"""WF5 terms a learned speed-up never overrides: at them the car is at the tyres' limit
(the steering asks for more than the grip allows) or short of room (a wall or a box on its
arc). Speeding up there ran the car wide (Budapest, lap 3: +1 m/s at the steering bound,
5 -> 7.7 m/s, into the outer wall) or into the e-stop (seed track, lap 1: +1 m/s over the
free distance). Nor where the friction circle of a loaded turn capped WF5's change. The
steering delta still applies, within the friction limit."""


class QlDriver:
    """WF5 plus a learned correction: one of 6 (steering, speed) deltas, held for a few scans.

    Holding an action for ``hold_scans`` scans gives each decision a visible effect on the
    car (the servo slews and the speed ramps over tens of milliseconds) and cuts the number
    of decisions per lap, which is what makes credit assignment learnable in minutes.
    """

    name = "ql"

    def __init__(
        self,
        car: CarConfig,
        model: Path | None = None,
        *,
        net: Mlp | None = None,
        meta: dict[str, Any] | None = None,
        policy: Policy | None = None,
    ) -> None:
        self._car = car
        self.base = Wf5Driver(car)
        if net is None or meta is None:
            net, meta = shipped(model or QL_MODEL)
        self.net, self.meta = net, meta
        self.spec = FeatureSpec.from_json(meta["features"])
        self.hold = int(meta["hold_scans"])
        self.margin = float(meta.get("margin", 0.0))
        self.policy: Policy = policy or self.greedy
        self.known = FeatureBox.from_meta(meta)
        self.action = 0
        self._count = 0
        self.fallbacks = 0  # decisions left to WF5 because the scan looked unfamiliar
        self.shielded = 0  # scans whose speed-up was dropped: WF5 was at the tyres' limit

    def greedy(self, features: FloatArray) -> int:
        """The best action, unless it beats "no delta" by no more than the model's margin:
        a Q estimate is noisy, and WF5 alone never crashes, so a delta must earn its place."""
        q = self.net.forward(features)
        best = int(np.argmax(q))
        return best if q[best] - q[NO_DELTA] > self.margin else NO_DELTA

    def reset(self) -> None:
        self.base.reset()
        self._count = 0

    def step(self, scan: Scan, params: LiveParams, state: VehicleEstimate) -> DriveRequest:
        req = self.base.step(scan, params, state)
        if req.limited_by in UNCORRECTED:
            return req
        if self._count % self.hold == 0:
            features = extract(scan, state.speed, self.spec)
            if self.known is not None and not self.known.holds(features):
                # Inputs outside what training saw (another track's widths, a speed it never
                # drove): the network's Q values there mean nothing, WF5's request stands.
                self.action = NO_DELTA
                self.fallbacks += 1
            else:
                self.action = self.policy(features)
        self._count += 1
        d_steer, d_speed = decode_action(self.action)
        if d_speed > 0.0 and (
            SpeedAdjust.GRIP in req.adjusted or req.limited_by in SHIELDED_LIMITS
        ):
            d_speed = 0.0
            self.shielded += 1
        # The friction limit binds the sum as it binds WF5 (docs/algorithms.md#physics): 0.15 rad
        # more at 8 m/s would ask the tyres for three times the grip they have.
        mu = params.general.dynamic_friction
        limit = steering_bound(
            params.wall_following, self._car, max(0.0, state.speed), TURN_GRIP * mu
        )
        steering = max(-limit, min(limit, req.steering + d_steer))
        speed = req.speed + d_speed
        adjusted = req.adjusted | SpeedAdjust.QL if d_speed > 0.0 else req.adjusted
        debug = {**req.debug, "ql_action": self.action}
        return replace(
            req, speed=speed, steering=steering, speed_limit=speed, adjusted=adjusted, debug=debug
        )
