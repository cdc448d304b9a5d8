"""A driver that cheats: ground-truth pose, pure pursuit on the speed profile's path.

It exists to check the simulator's physics: at 95 % of the friction-limited profile it must
lap cleanly, at 115 % the tyres must give up and the car slide off.
"""

from __future__ import annotations

import math

import numpy as np

from carctl.config import CarConfig
from carctl.messages import MotorCommand
from carctl.sim.profile import SpeedProfile
from carctl.sim.world import World


class OraclePilot:
    """Commands the VESC directly from the true state, every control tick."""

    def __init__(self, profile: SpeedProfile, car: CarConfig, factor: float) -> None:
        self.profile = profile
        self.car = car
        self.factor = factor
        self._i: int | None = None

    def on_scan(self, world: World) -> None:
        """The oracle needs no scan."""

    def _nearest(self, x: float, y: float) -> int:
        path = self.profile.path
        n = len(path)
        if self._i is None:
            d = path - np.array([x, y])
            self._i = int(np.argmin(np.einsum("ij,ij->i", d, d)))
            return self._i
        window = (self._i + np.arange(-20, 80)) % n
        d = path[window] - np.array([x, y])
        self._i = int(window[int(np.argmin(np.einsum("ij,ij->i", d, d)))])
        return self._i

    def on_tick(self, world: World, dt: float) -> MotorCommand:
        s = world.state
        car = self.car
        prof = self.profile
        n = len(prof.path)
        lf = car.cg_to_front_axle
        fx = s.x + lf * math.cos(s.yaw)  # track with the front axle (Stanley)
        fy = s.y + lf * math.sin(s.yaw)
        i = self._nearest(fx, fy)
        speed = max(abs(s.vx), 0.5)
        j = (i + 1) % n
        tx, ty = prof.path[j] - prof.path[i]
        heading = math.atan2(ty, tx)
        err_heading = (heading - s.yaw + math.pi) % (2 * math.pi) - math.pi
        dx, dy = fx - prof.path[i][0], fy - prof.path[i][1]
        lateral = (-dx * ty + dy * tx) / max(math.hypot(tx, ty), 1e-9)  # + = left of path
        # Curvature a little ahead covers the servo's delay and slew.
        k_ff = float(prof.kappa[(i + round(speed * 0.05 / prof.ds)) % n])
        yaw_rate_err = s.yaw_rate - s.vx * k_ff
        delta = (
            math.atan(car.wheelbase * k_ff)
            + err_heading
            - math.atan2(2.0 * lateral, speed + 1.0)
            - 0.05 * yaw_rate_err
        )
        # Anticipate the speed loop's lag so braking zones start in time.
        k = (i + round(speed * 0.15 / prof.ds)) % n
        target = self.factor * float(min(prof.v[i], prof.v[k]))
        return MotorCommand(servo=car.steering_to_servo(delta), erpm=car.speed_to_erpm(target))
