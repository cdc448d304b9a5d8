"""PID controller with a clamped integral (anti-windup), stepped once per scan.

Held against a wall in a long curve the error never crosses zero; an unclamped integral
would keep growing and overshoot the exit. Clamping it to ±``anti_windup`` bounds that.
"""

from __future__ import annotations

import math


class Pid:
    """PID on an error signal; the time step comes from the scan stamps."""

    def __init__(self) -> None:
        self.integral = 0.0
        self._last_error: float | None = None
        self._last_stamp: float | None = None

    def reset(self) -> None:
        self.integral = 0.0
        self._last_error = None
        self._last_stamp = None

    def step(
        self, error: float, stamp: float, p: float, i: float, d: float, windup: float
    ) -> float:
        """Controller output for ``error`` at time ``stamp`` (seconds)."""
        if not math.isfinite(error):
            error = 0.0
        dt = 0.0 if self._last_stamp is None else stamp - self._last_stamp
        if not (0.0 < dt < 1.0):  # first scan, clock jump or a long pause: no I and D
            dt = 0.0
        self.integral += error * dt
        limit = max(0.0, windup)
        self.integral = max(-limit, min(limit, self.integral))
        derivative = 0.0
        if dt > 0.0 and self._last_error is not None:
            derivative = (error - self._last_error) / dt
        self._last_error = error
        self._last_stamp = stamp
        return p * error + i * self.integral + d * derivative
