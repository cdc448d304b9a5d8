"""The car's own motion between scans, for a tracker that needs a fixed frame.

Without a map (WF5) the frame is the odometry's: the pose integrated from the VESC's wheel
speed and the steering. Only its short-term accuracy matters (a track lives a few
seconds), but that matters a lot: an error in the yaw rate ω makes a static object r metres
away seem to move at r·ω. The commanded steering runs ahead of the wheels (the servo's
delay and slew), so the wheel angle is modelled from the commands: the command of
``delay`` ago, reached at the servo's slew rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.tracking import Pose2

MAX_STEP = 0.2  # s: a longer gap between scans (a stall, a reset) is not integrated


@dataclass(frozen=True)
class ServoModel:
    delay: float = 0.02  # s from the command to the servo acting
    slew: float = 6.0  # rad/s


class Odometry:
    """The car's centre of mass in the odometry frame (starts at the origin)."""

    def __init__(self, wheelbase: float, servo: ServoModel | None = None) -> None:
        self.wheelbase = wheelbase
        self.servo = servo or ServoModel()
        self.pose = Pose2(0.0, 0.0, 0.0)
        self.stamp: float | None = None
        self.speed = 0.0
        self.yaw_rate = 0.0
        self.wheel_angle = 0.0
        self._commands: list[tuple[float, float]] = []  # (stamp, commanded steering)

    def reset(self) -> None:
        self.pose = Pose2(0.0, 0.0, 0.0)
        self.stamp = None
        self.speed = self.yaw_rate = self.wheel_angle = 0.0
        self._commands.clear()

    def _wheel(self, stamp: float, dt: float) -> float:
        """The modelled wheel angle at ``stamp``: the newest command at least ``delay`` old,
        approached at the slew rate from the last angle."""
        delay = self.servo.delay
        target = self.wheel_angle
        for t, cmd in self._commands:
            if t <= stamp - delay:
                target = cmd
        self._commands = [c for c in self._commands if c[0] > stamp - delay] or self._commands[-1:]
        step = self.servo.slew * dt
        return self.wheel_angle + max(-step, min(step, target - self.wheel_angle))

    def update(self, stamp: float, est: VehicleEstimate) -> Pose2:
        """Move by the motion since the last scan (midpoint rule) and return the pose."""
        self._commands.append((stamp, est.steering))
        speed = est.measured_speed if est.measured_speed is not None else est.speed
        if self.stamp is None or not 0.0 < stamp - self.stamp <= MAX_STEP:
            self.stamp = stamp
            self.speed = speed
            return self.pose
        dt = stamp - self.stamp
        self.stamp = stamp
        wheel = self._wheel(stamp, dt)
        v = 0.5 * (self.speed + speed)
        w0 = self.speed * math.tan(self.wheel_angle) / self.wheelbase
        w1 = speed * math.tan(wheel) / self.wheelbase
        yaw_rate = 0.5 * (w0 + w1)
        p = self.pose
        mid = p.yaw + 0.5 * yaw_rate * dt
        self.pose = Pose2(
            p.x + v * dt * math.cos(mid), p.y + v * dt * math.sin(mid), p.yaw + yaw_rate * dt
        )
        self.speed, self.yaw_rate, self.wheel_angle = speed, yaw_rate, wheel
        return self.pose
