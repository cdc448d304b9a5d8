"""How well a set of constants replays segments it was not fitted to.

A held-out segment is rolled out from the state its first scans show (nothing of it was
fitted), with the recorded commands; the replay is compared with what the LiDAR saw:
forward speed and yaw rate from the scan-matched poses, and the path.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from carctl.config import CarConfig, SimConfig
from carctl.messages import FloatArray
from carctl.pipeline.race import se2
from carctl.sysid.model import configs, rollout
from carctl.sysid.motion import Segment


@dataclass(frozen=True)
class Replay:
    """One segment: the recording's and the model's speed, yaw rate and path."""

    segment: Segment
    t: FloatArray  # mid-times of the scan intervals
    speed: FloatArray  # scan-matched forward speed of the LiDAR (= the car's)
    yaw_rate: FloatArray
    model_speed: FloatArray
    model_yaw_rate: FloatArray
    path: FloatArray  # scan-matched LiDAR positions in the recording's frame (n, 2)
    model_path: FloatArray

    @property
    def speed_rms(self) -> float:
        return float(np.sqrt(np.mean((self.model_speed - self.speed) ** 2)))

    @property
    def yaw_rate_rms(self) -> float:
        return float(np.sqrt(np.mean((self.model_yaw_rate - self.yaw_rate) ** 2)))

    @property
    def path_rms(self) -> float:
        d = self.model_path - self.path
        return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def measured_rates(seg: Segment) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Mid-times, forward speed and yaw rate between consecutive scans."""
    dt = np.diff(seg.scan_t)
    rel = np.array([se2.between(seg.lidar[i], seg.lidar[i + 1]) for i in range(len(dt))])
    dt = np.maximum(dt, 1e-6)
    return 0.5 * (seg.scan_t[1:] + seg.scan_t[:-1]), rel[:, 0] / dt, rel[:, 2] / dt


def replay(
    seg: Segment,
    car: CarConfig,
    sim: SimConfig,
    values: dict[str, float],
    mount_x: float,
) -> Replay:
    """Roll ``seg`` out with ``values`` from the state its scans and wheel speed show."""
    c, s = configs(car, sim, values)
    start = (seg.vx0 * car.speed_to_erpm_gain / c.speed_to_erpm_gain, seg.vy0, seg.r0)
    r = rollout(seg, c, s, start, mount_x)
    t, speed, yaw_rate = measured_rates(seg)
    n = min(len(r.lidar), len(seg.lidar))
    model_rel = r.lidar[:n]
    m_dt = np.maximum(np.diff(seg.scan_t[:n]), 1e-6)
    m_rel = np.array([se2.between(model_rel[i], model_rel[i + 1]) for i in range(n - 1)])
    origin = seg.origin
    return Replay(
        segment=seg,
        t=t[: n - 1],
        speed=speed[: n - 1],
        yaw_rate=yaw_rate[: n - 1],
        model_speed=m_rel[:, 0] / m_dt,
        model_yaw_rate=m_rel[:, 2] / m_dt,
        path=_place(origin, seg.lidar[:n]),
        model_path=_place(origin, model_rel),
    )


def _place(origin: FloatArray, rel: FloatArray) -> FloatArray:
    c, s = math.cos(origin[2]), math.sin(origin[2])
    out = np.empty((len(rel), 2))
    out[:, 0] = origin[0] + c * rel[:, 0] - s * rel[:, 1]
    out[:, 1] = origin[1] + s * rel[:, 0] + c * rel[:, 1]
    return out


def summary(replays: Sequence[Replay]) -> dict[str, float]:
    """RMS over all the replays' samples: speed (m/s), yaw rate (rad/s), path (m)."""
    if not replays:
        return {"speed_rms": math.nan, "yaw_rate_rms": math.nan, "path_rms": math.nan}
    sp = np.concatenate([r.model_speed - r.speed for r in replays])
    yr = np.concatenate([r.model_yaw_rate - r.yaw_rate for r in replays])
    pa = np.concatenate([np.sum((r.model_path - r.path) ** 2, axis=1) for r in replays])
    return {
        "speed_rms": float(np.sqrt(np.mean(sp**2))),
        "yaw_rate_rms": float(np.sqrt(np.mean(yr**2))),
        "path_rms": float(np.sqrt(np.mean(pa))),
    }
