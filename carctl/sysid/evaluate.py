"""How well a set of constants replays segments it was not fitted to.

A held-out segment is rolled out with the recorded commands from the state its first
scans show: the car's speed, sideways speed and yaw rate at its first scan are fitted to
its first ``START_FIT`` seconds with the constants held (differences of scan-matched poses
are too noisy a start: 1 cm over 25 ms is 0.4 m/s). The replay after that window is
compared with what the LiDAR saw: forward speed and yaw rate over ``RATE_SPAN`` scan
intervals of the scan-matched poses (the model's taken the same way), and the path; and
the model's wheel speed with the VESC's (both ERPM over the fitted gain). The wheel speed
is the better speed trace: differencing scan-matched poses 0.1 s apart has errors of
0.2-0.3 m/s at lap speeds (8 m/s) even for the true car, while the VESC's ERPM is
exact as long as the wheels do not spin or lock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

from carctl.config import CarConfig, SimConfig
from carctl.messages import FloatArray
from carctl.pipeline.race import se2
from carctl.sysid.fit import segment_residuals
from carctl.sysid.model import configs, rollout
from carctl.sysid.motion import Segment

START_FIT = 0.3  # s at a held-out segment's start its initial state is fitted to
RATE_SPAN = 4  # scan intervals a speed or yaw rate is taken over (0.1 s at 40 Hz)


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
    wheel_t: FloatArray  # VESC state times
    wheel_speed: FloatArray  # recorded ERPM / the fitted gain
    model_wheel_speed: FloatArray

    @property
    def speed_rms(self) -> float:
        return float(np.sqrt(np.mean((self.model_speed - self.speed) ** 2)))

    @property
    def wheel_speed_rms(self) -> float:
        return float(np.sqrt(np.mean((self.model_wheel_speed - self.wheel_speed) ** 2)))

    @property
    def yaw_rate_rms(self) -> float:
        return float(np.sqrt(np.mean((self.model_yaw_rate - self.yaw_rate) ** 2)))

    @property
    def path_rms(self) -> float:
        d = self.model_path - self.path
        return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def rates(t: FloatArray, lidar: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Mid-times, forward speed and yaw rate over ``RATE_SPAN`` scan intervals."""
    k = min(RATE_SPAN, len(t) - 1)
    dt = np.maximum(t[k:] - t[:-k], 1e-6)
    rel = np.array([se2.between(lidar[i], lidar[i + k]) for i in range(len(dt))])
    return 0.5 * (t[k:] + t[:-k]), np.hypot(rel[:, 0], rel[:, 1]) / dt, rel[:, 2] / dt


def start_state(
    seg: Segment, car: CarConfig, sim: SimConfig, guess: tuple[float, float, float], mount_x: float
) -> tuple[float, float, float]:
    """The state at the segment's first scan that best replays its first START_FIT s."""
    n = int(np.searchsorted(seg.scan_t, seg.t0 + START_FIT)) + 1
    m = int(np.searchsorted(seg.vesc_t, seg.t0 + START_FIT))
    if n < 4:
        return guess
    head = replace(
        seg,
        t1=float(seg.scan_t[n - 1]),
        scan_t=seg.scan_t[:n],
        lidar=seg.lidar[:n],
        events=seg.events[seg.events <= seg.scan_t[n - 1] + 1e-9],
        vesc_t=seg.vesc_t[:m],
        vesc_erpm=seg.vesc_erpm[:m],
    )

    def f(x: FloatArray) -> FloatArray:
        return segment_residuals(head, car, sim, (x[0], x[1], x[2]), mount_x)

    res = least_squares(f, np.array(guess), method="lm", max_nfev=60)
    return float(res.x[0]), float(res.x[1]), float(res.x[2])


def replay(
    seg: Segment,
    car: CarConfig,
    sim: SimConfig,
    values: dict[str, float],
    mount_x: float,
) -> Replay:
    """Roll ``seg`` out with ``values`` from the state its first scans show; the
    comparison starts after the window that state was fitted to."""
    c, s = configs(car, sim, values)
    guess = (seg.vx0 * car.speed_to_erpm_gain / c.speed_to_erpm_gain, seg.vy0, seg.r0)
    start = start_state(seg, c, s, guess, mount_x)
    r = rollout(seg, c, s, start, mount_x)
    n = min(len(r.lidar), len(seg.lidar))
    t, speed, yaw_rate = rates(seg.scan_t[:n], seg.lidar[:n])
    _, m_speed, m_yaw = rates(seg.scan_t[:n], r.lidar[:n])
    keep = t >= seg.t0 + START_FIT
    first = int(np.searchsorted(seg.scan_t[:n], seg.t0 + START_FIT))
    origin = seg.origin
    wheel = seg.vesc_t >= seg.t0 + START_FIT
    gain = c.speed_to_erpm_gain
    return Replay(
        segment=seg,
        t=t[keep],
        speed=speed[keep],
        yaw_rate=yaw_rate[keep],
        model_speed=m_speed[keep],
        model_yaw_rate=m_yaw[keep],
        path=_place(origin, seg.lidar[first:n]),
        model_path=_place(origin, r.lidar[first:n]),
        wheel_t=seg.vesc_t[wheel],
        wheel_speed=seg.vesc_erpm[wheel] / gain,
        model_wheel_speed=r.erpm[wheel] / gain,
    )


def _place(origin: FloatArray, rel: FloatArray) -> FloatArray:
    c, s = math.cos(origin[2]), math.sin(origin[2])
    out = np.empty((len(rel), 2))
    out[:, 0] = origin[0] + c * rel[:, 0] - s * rel[:, 1]
    out[:, 1] = origin[1] + s * rel[:, 0] + c * rel[:, 1]
    return out


def summary(replays: Sequence[Replay]) -> dict[str, float]:
    """RMS over all the replays' samples: scan-matched speed (m/s), wheel speed (m/s),
    yaw rate (rad/s), path (m)."""
    if not replays:
        return {
            "speed_rms": math.nan,
            "wheel_speed_rms": math.nan,
            "yaw_rate_rms": math.nan,
            "path_rms": math.nan,
        }
    ws = np.concatenate([r.model_wheel_speed - r.wheel_speed for r in replays])
    sp = np.concatenate([r.model_speed - r.speed for r in replays])
    yr = np.concatenate([r.model_yaw_rate - r.yaw_rate for r in replays])
    pa = np.concatenate([np.sum((r.model_path - r.path) ** 2, axis=1) for r in replays])
    return {
        "speed_rms": float(np.sqrt(np.mean(sp**2))),
        "wheel_speed_rms": float(np.sqrt(np.mean(ws**2))) if len(ws) else math.nan,
        "yaw_rate_rms": float(np.sqrt(np.mean(yr**2))),
        "path_rms": float(np.sqrt(np.mean(pa))),
    }
