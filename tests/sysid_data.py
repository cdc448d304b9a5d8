"""Constructed identification data: segments whose measurements are the model's own
rollout with known constants, so a fit must find exactly those constants."""

from __future__ import annotations

import math

import numpy as np

from carctl.config import CarConfig, SimConfig
from carctl.messages import FloatArray
from carctl.sysid.model import configs, rollout
from carctl.sysid.motion import LOOKBACK, Segment

TICK, SCAN, VESC = 0.01, 0.025, 0.02
LENGTH = 1.5
MOUNT_X = 0.2


def _segment(
    t0: float,
    speed: FloatArray,
    steering: FloatArray,
    brake: FloatArray,
    start: tuple[float, float, float],
    car: CarConfig,
) -> Segment:
    """A segment with commands (per tick from LOOKBACK before t0) and empty measurements."""
    n_cmd = len(speed)
    cmd_t = t0 - LOOKBACK + TICK * np.arange(n_cmd)
    erpm = np.where(np.isnan(brake), speed * car.speed_to_erpm_gain, np.nan)
    servo = np.array([car.steering_to_servo(float(d)) for d in steering])
    scan_t = t0 + SCAN * np.arange(round(LENGTH / SCAN) + 1)
    vesc_t = t0 + VESC * np.arange(1, round(LENGTH / VESC) + 1)
    ticks = cmd_t[(cmd_t >= t0 - 1e-9) & (cmd_t <= scan_t[-1] + 1e-9)]
    events = np.unique(np.round(np.concatenate((scan_t, ticks)), 9))
    return Segment(
        drive=0,
        t0=t0,
        t1=float(scan_t[-1]),
        scan_t=scan_t,
        lidar=np.zeros((len(scan_t), 3)),
        origin=np.zeros(3),
        events=events,
        cmd_t=cmd_t,
        cmd_servo=servo,
        cmd_erpm=erpm,
        cmd_brake=brake,
        vesc_t=vesc_t,
        vesc_erpm=np.zeros(len(vesc_t)),
        vx0=start[0],
        vy0=start[1],
        r0=start[2],
        mean_speed=float(np.nanmean(speed)),
    )


def _plans() -> list[tuple[FloatArray, FloatArray, FloatArray, tuple[float, float, float]]]:
    """Commands that show every constant: speed steps, brakes at two currents, circles
    into and beyond the limit, steering steps, braking in a turn."""
    n = round((LOOKBACK + LENGTH) / TICK) + 1
    t = np.arange(n) * TICK - LOOKBACK
    nan = np.full(n, np.nan)
    plans = []
    # Full throttle from a roll, then holding.
    speed = np.where(t < 0.1, 1.0, 3.5)
    plans.append((speed, np.full(n, 0.02), nan.copy(), (1.0, 0.0, 0.06)))
    # Light then firm braking from speed.
    brake = np.where(t < 0.0, np.nan, np.where(t < 0.7, 1.5, 6.0))
    plans.append((np.full(n, 3.5), np.zeros(n), brake, (3.5, 0.0, 0.0)))
    # Steady speeds (drag against rolling resistance, the speed loop).
    plans.append((np.where(t < 0.5, 2.0, 4.0), np.zeros(n), nan.copy(), (2.0, 0.0, 0.0)))
    # Circles: below, at and beyond the front's limit, with steering steps.
    for v in (2.0, 3.0, 3.6):
        steer = np.where((t > 0.4) & (t < 0.75), 0.1, 0.3)
        r0 = v * math.tan(0.3) / 0.325 * 0.9
        plans.append((np.full(n, v), steer, nan.copy(), (v, 0.0, r0)))
    # Braking in the turn (the rear's grip) and to the right.
    brake = np.where(t < 0.2, np.nan, 9.0)
    plans.append((np.full(n, 3.2), np.full(n, 0.3), brake, (3.2, 0.0, 2.6)))
    plans.append((np.full(n, 3.2), np.full(n, -0.3), nan.copy(), (3.2, 0.0, -2.6)))
    return plans


def constructed(car: CarConfig, sim: SimConfig, truth: dict[str, float]) -> list[Segment]:
    """The segments with their measurements made by the model with ``truth``."""
    true_car, true_sim = configs(car, sim, truth)
    out = []
    for i, (speed, steer, brake, start) in enumerate(_plans()):
        # Commands are sent in the configured car's units; the true car obeys its own.
        seg = _segment(20.0 * i, speed, steer, brake, start, car)
        r = rollout(seg, true_car, true_sim, start, MOUNT_X)
        # The data's own state guesses are a little off, as from real scans.
        guess = (start[0] * car.speed_to_erpm_gain / true_car.speed_to_erpm_gain, 0.0, start[2])
        seg = Segment(
            **{
                **seg.__dict__,
                "lidar": r.lidar,
                "vesc_erpm": r.erpm,
                "vx0": guess[0] * 1.02,
                "vy0": 0.0,
                "r0": guess[2] * 0.95,
            }
        )
        out.append(seg)
    return out
