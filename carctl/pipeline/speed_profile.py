"""The friction-circle speed profile along a closed path: the fastest speed at each point.

A forward-backward pass: the corner limit v = sqrt(μ g / |κ|) capped at the top speed, then
acceleration (the motor's, less rolling resistance and drag) and braking (the brakes',
plus resistance and drag), each limited to what the friction circle leaves beside the
lateral load of the curve. Both the simulator's ``carctl track info`` and the race driver
on the car use it, so it lives here, below either of them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from carctl.config import CarConfig, SimConfig
from carctl.messages import FloatArray

G = 9.81


@dataclass(frozen=True)
class CarLimits:
    """What bounds the car's speed besides grip: top speed, motor, brakes, resistance."""

    top_speed: float
    motor_accel: float  # m/s², what the motor can give
    brake_decel: float  # m/s², what the brakes can give at full current
    rolling: float  # m/s²
    drag: float  # 1/m: a = drag · v²
    ramp: float = math.inf  # m/s²: how fast the commanded speed may change (the controller)

    @classmethod
    def of(cls, car: CarConfig, sim: SimConfig) -> CarLimits:
        """The limits of ``car`` with the drivetrain constants of ``sim`` (the shipped model
        of the real car's motor, brakes and drag)."""
        return cls(
            top_speed=car.top_speed,
            motor_accel=sim.motor_accel_max,
            brake_decel=car.max_brake_current * sim.brake_decel_per_amp,
            rolling=sim.rolling_resistance,
            drag=sim.drag,
        )


def corner_limit(kappa: FloatArray, mu: float, top_speed: float) -> FloatArray:
    """sqrt(μ g / |κ|), capped at ``top_speed``."""
    out: FloatArray = np.minimum(top_speed, np.sqrt(mu * G / np.maximum(np.abs(kappa), 1e-9)))
    return out


def friction_profile(kappa: FloatArray, ds: float, mu: float, limits: CarLimits) -> FloatArray:
    """The speed at each of the evenly spaced (``ds``) points of a closed path of curvature
    ``kappa``, driven at friction ``mu``."""
    mg = mu * G
    v_corner = corner_limit(kappa, mu, limits.top_speed)
    brake_max = min(mg, limits.brake_decel)
    n = len(kappa)
    start = int(np.argmin(v_corner))
    order = (np.arange(n) + start) % n
    vc = v_corner[order]
    kp = np.abs(kappa[order])
    v = vc.copy()
    for _ in range(2):  # the second round settles the wrap-around
        for i in range(n):
            j = (i + 1) % n
            lat = v[i] * v[i] * kp[i]
            a = min(limits.motor_accel, math.sqrt(max(0.0, mg * mg - lat * lat)))
            a -= limits.rolling + limits.drag * v[i] * v[i]
            v[j] = min(v[j], math.sqrt(max(0.0, v[i] * v[i] + 2.0 * ds * max(a, 0.0))))
        for i in range(n - 1, -1, -1):
            j = (i + 1) % n
            lat = v[j] * v[j] * kp[j]
            a = min(brake_max, math.sqrt(max(0.0, mg * mg - lat * lat)))
            a += limits.rolling + limits.drag * v[j] * v[j]
            v[i] = min(v[i], math.sqrt(v[j] * v[j] + 2.0 * ds * a))
    out = np.empty(n)
    out[order] = v
    return out


def lap_time(v: FloatArray, ds: float) -> float:
    """Time to drive once round a closed path at speeds ``v`` on points ``ds`` apart."""
    v_next = np.roll(v, -1)
    return float(np.sum(2.0 * ds / np.maximum(v + v_next, 1e-6)))


class GripRoom(Protocol):
    """What the tyres allow beside a turn (``handling.GripTable``), m/s²."""

    def lateral_max(self, speed: FloatArray) -> FloatArray: ...

    def room(self, a_lat: float, speed: float) -> tuple[float, float]: ...

    def cornering_drag(self, a_lat: float) -> float: ...


def grip_profile(
    kappa: FloatArray,
    ds: float,
    limits: CarLimits,
    grip: GripRoom,
    cap: FloatArray | None = None,
) -> FloatArray:
    """As :func:`friction_profile`, with the tyres' room from ``grip`` instead of a plain
    circle of radius μ g: the race driver's stricter model (load transfer, the drive a turn
    needs against the resistances and the cornering drag, a share of the grip kept in
    hand), while ``carctl track info`` keeps the plain circle. ``cap`` is a further speed
    bound per point (the race driver's clearance to the walls ahead)."""
    k_abs = np.maximum(np.abs(kappa), 1e-9)
    v_corner = np.full(len(kappa), limits.top_speed)
    for _ in range(6):  # the turn a speed can hold shrinks with it (drag): settle
        v_corner = np.minimum(limits.top_speed, np.sqrt(grip.lateral_max(v_corner) / k_abs))
    if cap is not None:
        v_corner = np.minimum(v_corner, cap)
    n = len(kappa)
    start = int(np.argmin(v_corner))
    order = (np.arange(n) + start) % n
    kp = np.abs(kappa[order])
    v = v_corner[order].copy()
    for _ in range(2):  # the second round settles the wrap-around
        for i in range(n):
            j = (i + 1) % n
            lat = v[i] * v[i] * kp[i]
            a = min(limits.motor_accel, grip.room(lat, v[i])[0])
            a -= limits.rolling + limits.drag * v[i] * v[i] + grip.cornering_drag(lat)
            a = min(a, limits.ramp)
            v[j] = min(v[j], math.sqrt(max(0.0, v[i] * v[i] + 2.0 * ds * max(a, 0.0))))
        for i in range(n - 1, -1, -1):
            j = (i + 1) % n
            lat = v[j] * v[j] * kp[j]
            a = min(limits.brake_decel, grip.room(lat, v[j])[1])
            a += limits.rolling + limits.drag * v[j] * v[j] + grip.cornering_drag(lat)
            a = min(a, limits.ramp)
            v[i] = min(v[i], math.sqrt(v[j] * v[j] + 2.0 * ds * a))
    out = np.empty(n)
    out[order] = v
    return out


def planned_acceleration(v: FloatArray, ds: float) -> FloatArray:
    """dv/dt along a closed profile: (v_{i+1}² − v_i²) / 2 ds, centred on each point."""
    v2 = v * v
    out: FloatArray = (np.roll(v2, -1) - np.roll(v2, 1)) / (4.0 * ds)
    return out
