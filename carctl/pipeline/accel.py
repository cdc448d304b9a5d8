"""Acceleration controller (docs/algorithms.md#acceleration-controller-and-control-step).

Requested speeds jump; tyres cannot. Every control tick the commanded speed moves toward
the request by at most ``a * dt`` with ``a = mu * g``, so the wheels never spin or lock by
command, and the commanded speed doubles as the speed estimate when nothing better exists.
"""

from __future__ import annotations

G = 9.81


class AccelerationController:
    """Slew-rate limiter on the commanded speed, stepped at the control rate (100 Hz)."""

    def __init__(self, speed: float = 0.0) -> None:
        self.speed = float(speed)

    def reset(self, speed: float = 0.0) -> None:
        self.speed = float(speed)

    def step(self, requested: float, mu: float, dt: float) -> float:
        max_delta = max(0.0, mu) * G * max(0.0, dt)
        delta = requested - self.speed
        if delta > max_delta:
            delta = max_delta
        elif delta < -max_delta:
            delta = -max_delta
        self.speed += delta
        return self.speed
