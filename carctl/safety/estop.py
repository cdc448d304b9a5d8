"""Emergency stop: an object in the car's corridor inside its stopping distance brakes.

The seed braked for anything within a fixed 0.7 m window ahead, which is too late at 7 m/s
and too eager at walking pace. Here the window is the corridor the car sweeps along its
current steering arc (its width plus a margin each side) out to the distance it needs to
stop, v²/(2 μ g) plus a margin, measured from the front bumper along the arc. A straight
corridor would brake for the outer wall in every curve, and at turn-in the requested arc
still points at it, so the stop fires only if every arc from straight on to the tightest
the tyres allow on the requested side is blocked. The stop holds
until the corridor has been clear for a hold time, so a flickering return cannot make the
car lurch. The corridor's geometry is :mod:`carctl.pipeline.sweep`, which the race driver
uses to slow down before the stop would have to.
"""

from __future__ import annotations

from carctl.config import CarConfig, SafetyConfig
from carctl.messages import Scan
from carctl.pipeline.sweep import Sweep, stopping_distance

__all__ = ["EmergencyStop", "stopping_distance"]


class EmergencyStop:
    def __init__(self, config: SafetyConfig, car: CarConfig, mount_x: float) -> None:
        self.config = config
        self.car = car
        self.mount_x = mount_x
        self.sweep = Sweep(car, mount_x, config.estop_side_margin, config.estop_min_beams)
        self.active = False
        self.nearest = float("inf")
        self._last_hit = float("-inf")
        self._scan: Scan | None = None

    def update(
        self, scan: Scan | None, speed: float, mu: float, now: float, steering: float = 0.0
    ) -> bool:
        """``True`` while the car must brake for an object ahead."""
        if not self.config.emergency_stop:
            self.active = False
            return False
        if scan is not None and abs(speed) >= self.config.estop_min_speed and speed > 0:
            reach = stopping_distance(speed, mu, self.config.estop_margin)
            if scan is not self._scan:  # once per scan (40 Hz), not per tick (100 Hz)
                self._scan = scan
                self.nearest = self.sweep.free_path(scan, speed, mu, steering)
            if self.nearest < reach:
                self._last_hit = now
        self.active = now - self._last_hit < self.config.estop_hold
        return self.active

    @property
    def state(self) -> str:
        if not self.config.emergency_stop:
            return "off"
        return f"STOP (object {self.nearest:.2f} m)" if self.active else "clear"
