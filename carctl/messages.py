"""Values that flow between the devices, the pipeline and the control loop.

Each is an immutable snapshot with the time it was taken, so consumers can judge its age.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Flag, StrEnum, auto
from functools import cache, cached_property
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

CONTROL_DT = 0.01
"""s: the control loop's period. Every motor command is one tick's, in every mode."""


@dataclass(frozen=True)
class Scan:
    """One LiDAR revolution in the car frame (x forward, y left, angles CCW).

    Invalid returns are ``inf`` (no echo or beyond range) or ``nan`` (corrupt).
    """

    ranges: FloatArray
    angle_min: float
    angle_increment: float
    stamp: float
    range_min: float = 0.02
    range_max: float = 30.0
    sensor_stamp: float | None = None

    @cached_property
    def angles(self) -> FloatArray:
        n = self.ranges.shape[0]
        return self.angle_min + self.angle_increment * np.arange(n, dtype=np.float64)

    @property
    def angle_max(self) -> float:
        return float(self.angle_min + self.angle_increment * (self.ranges.shape[0] - 1))


class SpeedLimit(StrEnum):
    """Why a driver asks for the speed it does: the term that bound it (the HUD shows it,
    recovery reads it, recordings keep it). The values are the words logs always had."""

    NONE = ""
    MAX_SPEED = "max_speed"
    MIN_SPEED = "min_speed"  # WF5's floor
    CORNER = "corner"  # sqrt(mu g r) of the curve ahead
    BRAKING = "braking"  # the braking envelope toward the curve
    PREVIEW = "preview"  # the corner speeds along the path ahead
    STEERING = "steering"  # the corner speed of the steering asked for
    EMERGENCY = "emergency"  # WF5 steering far beyond its limit
    FREE_DISTANCE = "free_distance"  # stopping room ahead
    OBSTACLE = "obstacle"  # passing or stopping for an obstacle
    RADIUS = "radius"  # WF2's wall-circle radius term
    ERROR = "error"  # WF2's lateral-error term
    RAMP = "ramp"  # WF2's acceleration ramp
    NO_WALLS = "no walls"  # the driver sees nothing to follow: stop
    NO_FIELD_OF_VIEW = "no field of view"
    RECOVERY = "recovery"  # backing off a block
    STUCK = "stuck"  # standing after the back-offs gave up
    LEARNED = "imitation"  # a learned driver's own speed
    RACELINE = "raceline"  # the raceline's planned speed
    RACE_CAP = "race cap"  # race mode's live speed cap (mapping, fallback)
    FOLLOW = "racing: follow"  # the racing layer: a time gap behind a car ahead
    CORRIDOR = "racing: corridor"  # the racing layer: a car in the lane ahead, no leader
    PASS = "racing: pass"  # the racing layer: the lane's room while passing
    ABORT = "racing: abort"  # the racing layer: dropping back out of a given-up pass
    RETURN = "racing: return"  # the racing layer: back onto the line after a pass
    THROTTLE = "throttle"  # teleop
    REVERSE = "reverse"
    BRAKE_TRIGGER = "brake trigger"
    CALIBRATION = "calibration"  # the scripted calibration drive


RACING_LIMITS = frozenset(
    {SpeedLimit.FOLLOW, SpeedLimit.CORRIDOR, SpeedLimit.PASS, SpeedLimit.ABORT, SpeedLimit.RETURN}
)
"""The terms the racing layer adds (docs/racing.md)."""


class SpeedAdjust(Flag):
    """What changed the bound term's speed afterwards."""

    NONE = 0
    GRIP = auto()  # held to what the friction circle leaves in a loaded turn
    QL = auto()  # raised by the Q-learning hybrid's correction


@dataclass(frozen=True)
class DriveRequest:
    """What a driver wants: a speed and a steering angle, plus why (for the HUD)."""

    speed: float
    steering: float
    stamp: float
    speed_limit: float = float("inf")
    limited_by: SpeedLimit = SpeedLimit.NONE
    debug: dict[str, Any] = field(default_factory=dict)
    adjusted: SpeedAdjust = SpeedAdjust.NONE
    # The calibration drive's tests (carctl.pipeline.calibration); every other driver
    # leaves them alone. ``brake_current``: hold this brake current (A, capped at the
    # car's maximum) instead of a speed, to measure the brakes below the tyres' limit.
    # ``unramped``: skip the acceleration ramp, so the motor's own limit shows.
    brake_current: float | None = None
    unramped: bool = False

    @property
    def limit_label(self) -> str:
        """``corner+grip``: the term and its adjustments, as logs and the HUD show them."""
        return request_label(self.limited_by, self.adjusted)


@cache  # a few dozen pairs at most; walking the flags costs µs on every scan
def request_label(limit: SpeedLimit, adjusted: SpeedAdjust) -> str:
    flags = [f.name.lower() for f in SpeedAdjust if f in adjusted and f.name]
    return "+".join([limit.value, *flags])


def parse_limit(label: str) -> tuple[SpeedLimit, SpeedAdjust]:
    """The inverse of :attr:`DriveRequest.limit_label`; unknown words (a recording from a
    version with other terms) read as :attr:`SpeedLimit.NONE`."""
    term, *flags = label.split("+")
    try:
        limit = SpeedLimit(term)
    except ValueError:
        limit = SpeedLimit.NONE
    adjusted = SpeedAdjust.NONE
    for name in flags:
        adjusted |= SpeedAdjust.__members__.get(name.upper(), SpeedAdjust.NONE)
    return limit, adjusted


def finite_request(req: DriveRequest) -> bool:
    """A request the motor may be given: a NaN or an infinity is a fault, never a speed."""
    ok = math.isfinite(req.speed) and math.isfinite(req.steering)
    return ok and (req.brake_current is None or math.isfinite(req.brake_current))


@dataclass(frozen=True)
class MotorCommand:
    """Exactly what the VESC receives in one control tick.

    Either ``erpm`` (speed control) or ``brake_current`` (amperes, >= 0) is set; the servo
    position is always sent (0..1).
    """

    servo: float
    erpm: float | None = None
    brake_current: float | None = None

    def __post_init__(self) -> None:
        if (self.erpm is None) == (self.brake_current is None):
            raise ValueError("exactly one of erpm and brake_current must be set")


DemandMode = Literal["rpm", "current", "brake", "coast"]


@dataclass(frozen=True)
class MotorDemand:
    """What VESC firmware asks of the motor: an ERPM, a motor current (A), a brake current
    (A), or nothing (coast). Any controller's commands end up as one of these."""

    mode: DemandMode
    value: float = 0.0
