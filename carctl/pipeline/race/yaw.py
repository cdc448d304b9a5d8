"""The car's yaw rate and body slip, estimated from what it was told to do.

There is no gyro. Near the friction limit the car's yaw answers a steering change with a
large overshoot (a step of 5° at 7.6 m/s peaks 45 % above its steady yaw rate 0.2 s later
and rings for half a second), so a controller that steers by its steady-state map alone
over-rotates the car into every bend: its nose then points far into the turn, where the
emergency stop sees the inner wall, and it spins. A damping term on the yaw rate cures
that, and the yaw rate comes from here: the single-track model of
:mod:`carctl.pipeline.race.handling` (the same tyres, loads and knee) integrated over
the steering the car was commanded, after the actuation delay and at the servo's slew,
at the wheel speed. Each scan it is pulled toward the yaw rate the localisation measures
(the heading change over a few scans), so it does not drift from the real car.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from carctl.pipeline.race import se2
from carctl.pipeline.race.handling import Handling

STEP = 0.005
"""s: integration step (the yaw mode is fast: ~ 10 rad/s at racing speeds)."""

MEASURED_GAIN = 0.1
"""Share of the gap to the measured yaw rate closed per scan."""

MEASURED_SPAN = 4
"""Scans the measured yaw rate is taken over (heading noise / span)."""


@dataclass(frozen=True)
class Actuation:
    """How a steering command reaches the wheels."""

    delay: float = 0.02  # s, command to servo
    slew: float = 6.0  # rad/s


class YawObserver:
    """Sideslip velocity and yaw rate of the car's single-track model."""

    def __init__(self, actuation: Actuation | None = None) -> None:
        self.actuation = actuation or Actuation()
        self.vy = 0.0
        self.r = 0.0
        self.wheel = 0.0  # rad, the front wheel's angle now
        self._pending: deque[tuple[float, float]] = deque()  # (time it acts, angle)
        self._target = 0.0
        self._time: float | None = None
        self._headings: deque[tuple[float, float]] = deque(maxlen=MEASURED_SPAN + 1)

    def reset(self) -> None:
        self.vy = self.r = self.wheel = self._target = 0.0
        self._pending.clear()
        self._time = None
        self._headings.clear()

    def command(self, stamp: float, steering: float) -> None:
        """The steering just commanded (it acts after the actuation delay)."""
        self._pending.append((stamp + self.actuation.delay, steering))

    def advance(self, stamp: float, speed: float, handling: Handling, a_long: float) -> None:
        """Integrate the model to ``stamp`` at ``speed`` (the wheel speed)."""
        if self._time is None:
            self._time = stamp
            return
        t = self._time
        while t < stamp - 1e-9:
            dt = min(STEP, stamp - t)
            while self._pending and self._pending[0][0] <= t + 1e-12:
                self._target = self._pending.popleft()[1]
            move = self.actuation.slew * dt
            self.wheel += max(-move, min(move, self._target - self.wheel))
            self.vy, self.r = handling.lateral_step(self.vy, self.r, speed, self.wheel, a_long, dt)
            t += dt
        self._time = stamp

    def measure(self, stamp: float, heading: float) -> None:
        """A heading from the localisation: the yaw rate over the last scans corrects the
        model's."""
        self._headings.append((stamp, heading))
        if len(self._headings) < 2:
            return
        (t0, h0), (t1, h1) = self._headings[0], self._headings[-1]
        if t1 - t0 < 1e-3:
            return
        measured = se2.wrap(h1 - h0) / (t1 - t0)
        self.r += MEASURED_GAIN * (measured - self.r)

    def slip(self, speed: float) -> float:
        """The body slip angle (rad) of the model now."""
        return math.atan2(self.vy, max(speed, 0.5))
