"""The control step: the one place that turns a driver's request into a motor command.

It runs at 100 Hz, ramps the commanded speed with the acceleration controller and converts
speed and steering into ERPM and servo position with the car's constants. A request to
stand still (or none at all) becomes a brake command, never a creeping ERPM.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from carctl.config import CarConfig
from carctl.messages import CONTROL_DT, DriveRequest, MotorCommand
from carctl.pipeline.accel import AccelerationController

STANDSTILL = 0.05  # m/s: below this a zero request brakes instead of holding ERPM 0


@dataclass(frozen=True)
class ControlOutput:
    command: MotorCommand
    speed: float  # the commanded speed after the ramp
    steering: float


__all__ = ["CONTROL_DT", "STANDSTILL", "ControlOutput", "Controller"]


class Controller:
    """Request → ramped speed → MotorCommand, every tick."""

    def __init__(self, car: CarConfig) -> None:
        self.car = car
        self.accel = AccelerationController()

    def reset(self) -> None:
        self.accel.reset()

    def brake(self) -> ControlOutput:
        """Full brake, wheels straight; also resets the ramp so motion restarts from zero."""
        self.accel.reset()
        cmd = MotorCommand(servo=self.car.servo_center, brake_current=self.car.max_brake_current)
        return ControlOutput(cmd, 0.0, 0.0)

    def tick(
        self, request: DriveRequest | None, mu: float, dt: float = CONTROL_DT
    ) -> ControlOutput:
        if request is None or not (
            math.isfinite(request.speed) and math.isfinite(request.steering)
        ):
            return self.brake()
        limit = self.car.max_steering_angle
        steering = max(-limit, min(limit, request.steering))
        top = self.car.top_speed
        target = max(-top, min(top, request.speed))
        servo = self.car.steering_to_servo(steering)
        if request.brake_current is not None:  # the calibration drive's brake test
            self.accel.reset()
            amps = max(0.0, min(self.car.max_brake_current, request.brake_current))
            return ControlOutput(MotorCommand(servo=servo, brake_current=amps), 0.0, steering)
        if request.unramped:  # the calibration drive's full-throttle test
            self.accel.reset(target)
        speed = self.accel.step(target, mu, dt)
        if abs(target) < STANDSTILL and abs(speed) < STANDSTILL:
            self.accel.reset()
            cmd = MotorCommand(servo=servo, brake_current=self.car.max_brake_current)
            return ControlOutput(cmd, 0.0, steering)
        return ControlOutput(
            MotorCommand(servo=servo, erpm=self.car.speed_to_erpm(speed)), speed, steering
        )
