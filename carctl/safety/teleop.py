"""Manual driving from the gamepad: right trigger throttle, left trigger brake/reverse,
left stick steering, with a speed cap and the speed-dependent steering limit.

The steering limit is the same friction-circle formula the drivers use
(:func:`carctl.pipeline.physics.steering_limit`), so a full stick at speed turns as
tightly as the tyres hold and no tighter.
"""

from __future__ import annotations

from carctl.config import CarConfig, SafetyConfig
from carctl.hw.gamepad import GamepadState
from carctl.messages import DriveRequest, SpeedLimit
from carctl.pipeline.physics import steering_limit

MOVING = 0.1  # m/s: above this the left trigger brakes instead of reversing


def manual_request(
    pad: GamepadState,
    speed: float,
    mu: float,
    car: CarConfig,
    config: SafetyConfig,
    now: float,
    *,
    cap: float | None = None,
) -> DriveRequest:
    """The teleop request for this tick; ``cap`` lowers the top speed (battery crawl)."""
    top = config.manual_max_speed if cap is None else min(cap, config.manual_max_speed)
    reverse = config.manual_reverse_speed if cap is None else min(cap, config.manual_reverse_speed)
    throttle, back = pad.right_trigger, pad.left_trigger
    if back > 0.0 and speed > MOVING:
        target, why = 0.0, SpeedLimit.BRAKE_TRIGGER
    elif back > 0.0:
        target, why = -back * reverse, SpeedLimit.REVERSE
    else:
        target, why = throttle * top, SpeedLimit.THROTTLE
    limit = min(car.max_steering_angle, steering_limit(abs(speed), mu, car.wheelbase))
    # Stick right is positive, steering left (counter-clockwise) is positive.
    steering = -pad.left_x * limit
    return DriveRequest(target, steering, now, speed_limit=top, limited_by=why)
