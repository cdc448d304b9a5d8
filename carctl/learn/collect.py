"""Training data for imitation: WF5's outputs on the scans of many fast-mode episodes.

One clean line around the track is what made the seed's imitation over-fit, so the
episodes start from perturbed poses (anywhere on the track, off the centreline, turned),
with perturbed friction assumptions and noise seeds, and, DAgger-style, some are driven by
the learner itself while WF5 only labels: the learner's own mistakes become the states it
learns to recover from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carctl.config import Config
from carctl.learn.episodes import make_pilot, place
from carctl.messages import DriveRequest, FloatArray, Scan, SpeedLimit
from carctl.params import LiveParams
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.learned.features import FeatureSpec, extract
from carctl.pipeline.learned.mlp import Mlp
from carctl.pipeline.wf5 import Wf5Driver
from carctl.sim.runner import SimSession
from carctl.sim.track import Track
from carctl.sim.world import World

SPEED_SCALE = 10.0
"""Speed labels are divided by this (m/s), steering labels by the car's steering limit."""


@dataclass(frozen=True)
class EpisodeSpec:
    """One data episode: where it starts, what the driver assumes, who drives."""

    seed: int
    s: float
    lateral: float
    yaw: float
    friction: float
    duration: float
    learner_drives: bool


class LabellingDriver:
    """Runs WF5 on every scan for the label; drives with WF5 or with the learner."""

    name = "wf5"  # the live parameter names WF5: it is the expert whose outputs are recorded

    def __init__(
        self,
        expert: Wf5Driver,
        spec: FeatureSpec,
        scale: FloatArray,
        learner: Mlp | None,
        steer_limit: float,
    ) -> None:
        self.expert = expert
        self.spec = spec
        self.scale = scale
        self.learner = learner
        self.steer_limit = steer_limit
        self.features: list[FloatArray] = []
        self.labels: list[tuple[float, float]] = []

    def reset(self) -> None:
        self.expert.reset()

    def step(self, scan: Scan, params: LiveParams, state: VehicleEstimate) -> DriveRequest:
        req = self.expert.step(scan, params, state)
        f = extract(scan, state.speed, self.spec)
        if req.limited_by is not SpeedLimit.NO_WALLS:  # WF5 gave up: no label worth learning
            self.features.append(f)
            self.labels.append((req.steering / self.scale[0], req.speed / self.scale[1]))
        if self.learner is None:
            return req
        out = self.learner.forward(f) * self.scale
        steering = max(-self.steer_limit, min(self.steer_limit, float(out[0])))
        speed = max(0.0, min(params.wall_following.max_speed, float(out[1])))
        return DriveRequest(speed, steering, scan.stamp)


def plan_episodes(
    n: int, track: Track, rng: np.random.Generator, duration: float, learner_share: float
) -> list[EpisodeSpec]:
    """``n`` random episodes; the first one always starts on the line like a real race."""
    out = []
    for i in range(n):
        half = float(np.min(track.width)) / 2.0
        out.append(
            EpisodeSpec(
                seed=int(rng.integers(0, 1_000_000)),
                s=-1.0 if i == 0 else float(rng.uniform(0.0, track.length)),
                lateral=0.0 if i == 0 else float(rng.uniform(-0.45, 0.45) * half),
                yaw=0.0 if i == 0 else float(rng.uniform(-0.25, 0.25)),
                friction=0.9 if i == 0 else float(rng.uniform(0.85, 0.95)),
                duration=duration,
                learner_drives=bool(rng.random() < learner_share),
            )
        )
    return out


def run_episode(
    track: Track,
    config: Config,
    ep: EpisodeSpec,
    spec: FeatureSpec,
    learner: Mlp | None,
) -> tuple[FloatArray, FloatArray]:
    """Features and normalised (steering, speed) labels of one episode."""
    world = World(track, config, seed=ep.seed)
    place(world, ep.s, ep.lateral, ep.yaw)
    scale = np.array([config.car.max_steering_angle, SPEED_SCALE])
    driver = LabellingDriver(
        Wf5Driver(config.car),
        spec,
        scale,
        learner if ep.learner_drives else None,
        config.car.max_steering_angle,
    )
    pilot = make_pilot(driver, config, world, {"general.dynamic_friction": ep.friction})
    session = SimSession(
        world, pilot, 1000, track_name=track.name, driver_name="wf5", max_sim_time=ep.duration
    )
    while not session.done:
        session.step()
    if not driver.features:
        return np.zeros((0, spec.size)), np.zeros((0, 2))
    return np.asarray(driver.features), np.asarray(driver.labels)
