"""The seed's driving physics (docs/algorithms.md#physics) as plain formulas.

Kept apart from the drivers so tests can hold each against a hand-computed value.
"""

from __future__ import annotations

import math

G = 9.81


def corner_speed(mu: float, radius: float) -> float:
    """Fastest speed through a curve of ``radius`` before the tyres slide: sqrt(μ g r)."""
    return math.sqrt(max(0.0, mu) * G * max(0.0, radius))


def braking_point(s: float, v0: float, vt: float, a: float, margin: float) -> float:
    """s_b = s/2 + (v0² − vt²)/(4a) + c: braking distance after accelerating to the peak."""
    return s / 2.0 + (v0 * v0 - vt * vt) / (4.0 * a) + margin


def peak_speed(s: float, v0: float, vt: float, a: float) -> float:
    """The highest speed reachable on ``s`` while still braking to ``vt`` at its end."""
    return math.sqrt(max(0.0, a * s + (v0 * v0 + vt * vt) / 2.0))


def braking_speed(s: float, v0: float, vt: float, a: float, margin: float) -> float:
    """Speed to request toward a curve ``s`` ahead: the peak while s > s_b, else ``vt``."""
    if a <= 0.0:
        return vt
    if s > braking_point(s, v0, vt, a, margin):
        return peak_speed(s, v0, vt, a)
    return vt


def braking_envelope(s: float, vt: float, a: float, margin: float) -> float:
    """The braking-point law as a speed cap: v0 < sqrt(vt² + 2a(s − 2c)) ⇔ s > s_b.

    Requesting this every scan brakes smoothly along the envelope instead of switching
    between the peak speed and ``vt`` at the braking point.
    """
    return math.sqrt(max(0.0, vt * vt + 2.0 * max(0.0, a) * max(0.0, s - 2.0 * margin)))


def min_turn_radius(speed: float, mu: float) -> float:
    """r_min = v²/(μ g), the tightest circle at ``speed`` without sliding."""
    if mu <= 0.0:
        return math.inf
    return speed * speed / (mu * G)


def steering_limit(speed: float, mu: float, wheelbase: float) -> float:
    """ψ_max = atan(d / sqrt(r_min² − (d/2)²)); π/2 when any angle is safe (slow)."""
    r = min_turn_radius(speed, mu)
    half = wheelbase / 2.0
    if not math.isfinite(r):
        return 0.0
    if r <= half:
        return math.pi / 2.0
    return math.atan(wheelbase / math.sqrt(r * r - half * half))


def radius_for_steering(angle: float, wheelbase: float) -> float:
    """Inverse of the steering limit: the turn radius a steering angle asks for."""
    t = math.tan(abs(angle))
    if t < 1e-9:
        return math.inf
    return math.sqrt((wheelbase / t) ** 2 + (wheelbase / 2.0) ** 2)


def lateral_acceleration(speed: float, steering: float, wheelbase: float) -> float:
    """a_lat = v² tan|δ| / d of the kinematic bicycle at ``speed`` and ``steering``."""
    return speed * speed * math.tan(min(abs(steering), 1.5)) / wheelbase


def longitudinal_room(
    speed: float, steering: float, mu: float, wheelbase: float, floor_share: float = 0.0
) -> float:
    """Acceleration (m/s²) the friction circle leaves beside the lateral load of a turn:
    sqrt((μ g)² − a_lat²), floored at ``floor_share`` of μ g."""
    grip = max(0.0, mu) * G
    lateral = lateral_acceleration(speed, steering, wheelbase)
    room = math.sqrt(max(0.0, grip * grip - lateral * lateral))
    return max(floor_share * grip, room)
