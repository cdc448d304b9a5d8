"""Planar poses (x, y, θ) as numpy triples: composition, inversion, applying to points."""

from __future__ import annotations

import math

import numpy as np

from carctl.messages import FloatArray


def wrap(angle: float) -> float:
    """An angle in [-π, π)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def pose(x: float, y: float, theta: float) -> FloatArray:
    return np.array([x, y, theta], dtype=np.float64)


def compose(a: FloatArray, b: FloatArray) -> FloatArray:
    """a ⊕ b: the pose b, given in a's frame, in the frame a is given in."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return pose(a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap(a[2] + b[2]))


def inverse(a: FloatArray) -> FloatArray:
    c, s = math.cos(a[2]), math.sin(a[2])
    return pose(-c * a[0] - s * a[1], s * a[0] - c * a[1], wrap(-a[2]))


def between(a: FloatArray, b: FloatArray) -> FloatArray:
    """a⁻¹ ⊕ b: where b lies seen from a."""
    return compose(inverse(a), b)


def transform(p: FloatArray, points: FloatArray) -> FloatArray:
    """Points (n, 2) in the frame of pose ``p`` → the frame ``p`` is given in."""
    c, s = math.cos(p[2]), math.sin(p[2])
    out = np.empty_like(points)
    out[:, 0] = c * points[:, 0] - s * points[:, 1] + p[0]
    out[:, 1] = s * points[:, 0] + c * points[:, 1] + p[1]
    return out


def odometry_step(speed: float, steering: float, wheelbase: float, dt: float) -> FloatArray:
    """The car's motion over ``dt`` on the kinematic bicycle: yaw rate v tan(δ) / L."""
    omega = speed * math.tan(steering) / wheelbase
    dtheta = omega * dt
    dist = speed * dt
    # Along the chord of the arc: exact for a constant speed and steering.
    half = 0.5 * dtheta
    return pose(dist * math.cos(half), dist * math.sin(half), dtheta)
