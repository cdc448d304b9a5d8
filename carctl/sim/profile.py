"""The friction-limited speed profile of a track and its physical minimum lap time.

A forward-backward pass over the smoothed centerline: the corner limit v = sqrt(mu g / k),
then acceleration and braking limited by what the friction circle leaves after cornering
and by the motor and brakes. It generalises the seed's track calculator, which gave corner
speed, radii and braking lengths for one idealised curve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from carctl.config import CarConfig, SimConfig
from carctl.messages import FloatArray
from carctl.pipeline.speed_profile import CarLimits, corner_limit, friction_profile, lap_time
from carctl.sim import geometry as geo
from carctl.sim.track import SAMPLE_SPACING, Track

G = 9.81


@dataclass(frozen=True)
class SpeedProfile:
    path: FloatArray  # smoothed centerline, evenly spaced, closed
    s: FloatArray
    kappa: FloatArray
    v: FloatArray
    v_corner: FloatArray  # the pure cornering limit before acceleration/braking
    mu: float
    ds: float

    @property
    def lap_time(self) -> float:
        return lap_time(self.v, self.ds)

    def speed_at(self, s: float) -> float:
        i = round((s % (self.ds * len(self.v))) / self.ds) % len(self.v)
        return float(self.v[i])


def smoothing_sigma(track: Track) -> float:
    """Points of Gaussian smoothing: rounds polygon kinks without cutting corners."""
    metres = 0.3
    return metres / SAMPLE_SPACING


def speed_profile(track: Track, mu: float, car: CarConfig, sim: SimConfig) -> SpeedProfile:
    path = geo.smooth_loop(track.centerline, smoothing_sigma(track))
    ds = geo.loop_length(path) / len(path)
    kappa = geo.curvature(path)
    # Curvature from second differences on a 5 cm grid is noisy; average over ~0.5 m.
    kappa = geo.smooth_loop(np.column_stack((kappa, kappa)), 0.25 / ds)[:, 0]
    v_corner = corner_limit(kappa, mu, car.top_speed)
    out = friction_profile(kappa, ds, mu, CarLimits.of(car, sim))
    return SpeedProfile(path, geo.arc_length(path), kappa, out, v_corner, mu, ds)


def track_figures(track: Track, mu: float, car: CarConfig, sim: SimConfig) -> dict[str, object]:
    """Everything ``carctl track info`` reports, JSON-ready."""
    prof = speed_profile(track, mu, car, sim)
    k_max = float(np.max(np.abs(prof.kappa)))
    r_min = 1.0 / k_max if k_max > 0 else math.inf
    v_c = math.sqrt(mu * G * r_min)
    a = min(mu * G, car.max_brake_current * sim.brake_decel_per_amp)
    v_top = float(prof.v.max())
    step = max(1, round(0.5 / prof.ds))
    return {
        "track": track.name,
        "mu": mu,
        "length_m": round(track.length, 3),
        "width_min_m": round(float(track.width.min()), 3),
        "width_mean_m": round(float(track.width.mean()), 3),
        "min_radius_m": round(r_min, 3),
        "corner_speed_min_radius_mps": round(v_c, 3),
        "braking_length_m": round((v_top**2 - v_c**2) / (2 * a), 3),
        "max_accel_mps2": round(min(mu * G, sim.motor_accel_max), 3),
        "top_speed_mps": round(car.top_speed, 3),
        "v_max_mps": round(v_top, 3),
        "v_min_mps": round(float(prof.v.min()), 3),
        "v_avg_mps": round(track.length / prof.lap_time, 3),
        "limit_lap_s": round(prof.lap_time, 3),
        "profile": {
            "s_m": [round(float(x), 2) for x in prof.s[::step]],
            "v_mps": [round(float(x), 3) for x in prof.v[::step]],
        },
    }
