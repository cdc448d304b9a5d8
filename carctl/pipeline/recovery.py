"""Backing off a block the car found no way past (WF5 with ``use_obstacle_avoidance``).

The planner stops the car short of a box it finds no line past, and a standing car stays
stuck: every forward arc still meets the box or a wall. Traced on the seed track
(placements 8, 22 and 26, the box at the exit of the second hairpin): the car comes out of
the bend with its nose toward the outer wall, 0.4 m behind the box, and at full lock no
forward arc clears both. A driver would back off and turn, and so does this: once the car
has stood ``WAIT_S`` before the block, it backs up for ``BACK_S`` at ``BACK_SPEED`` with
full lock away from the side its target lies on (backing up, that swings the nose toward
it), then drives on; again if it stops again.

Only after a stop the car braked for itself (it moved within ``ARMED_S``): a car put down
in front of a box does not back off by surprise when the dead-man is pressed. And only
while the path the body sweeps is clear of every return the LiDAR sees. It sees ±135°, so
the ground straight behind the car is blind: the car backs only over ground it has just
driven across, up to half a metre of it. That is kept as a credit of metres, which driving
forward earns and backing spends, so a car that stops, backs, creeps on and stops again
never ends up more than half a metre behind the farthest point it reached.

A block the car cannot get past in ``MAX_ATTEMPTS`` back-offs, none followed by
``PROGRESS_M`` of driving on, is one for a person: the car then stands, and its request
says ``stuck``, until the way ahead has read open for ``WAIT_S`` (a standing car's planner
sees a gap flicker open for a scan, and each such scan had it lurch toward the block).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from carctl.config import CarConfig
from carctl.messages import DriveRequest, FloatArray, SpeedLimit

WAIT_S = 0.5
"""s the car stands before the block before it backs off: the planner's stop is final,
not a scan on which the gap flickered shut."""

ARMED_S = 3.0
"""s after the car last moved within which a stop counts as one it braked for itself."""

BACK_S = 1.0
BACK_SPEED = 0.5
"""How long and how fast (m/s) the car backs off: at most 0.5 m, at walking pace; at full
lock (0.56 m turning radius) that turns the car by up to 50°."""

STILL = 0.1
"""m/s below which the car stands."""

MOVING = 0.2
"""m/s above which the car moves (in either direction)."""

STOP_CAUSES = (SpeedLimit.OBSTACLE, SpeedLimit.FREE_DISTANCE)
"""Speed terms whose zero is a block ahead (not the dead-man, not a missing wall)."""

MARGIN = 0.05
"""m kept between the body and a return on the path backed along."""

PATH_STEP = 0.05
"""m between the poses at which the body is tested along that path."""

REACH = BACK_S * BACK_SPEED
"""m of ground just driven across the car may back over (the most the credit holds)."""

MIN_BACK = 0.1
"""m of credit below which a back-off is not worth starting."""

MAX_ATTEMPTS = 3
"""Back-offs in a row without getting on, after which the car stands ``stuck``."""

PROGRESS_M = 1.0
"""m driven forward after a back-off that count as having got past the block."""

MAX_DT = 0.1
"""s of a gap between scans over which the speed is integrated at most: a stalled scan
stream must not earn credit for ground the car may not have crossed."""


@dataclass(frozen=True)
class Footprint:
    """The body in the LiDAR frame, and the rear axle the car turns about.

    The driver knows the car but not where the LiDAR sits on it, so the LiDAR is taken at
    the front of the body above the front axle: the body then reaches ``length`` behind
    it, 7.5 cm more than on the car of the report (LiDAR 0.2 m ahead of the centre of mass)."""

    rear: float  # m, x of the back of the body (negative)
    front: float  # m, x of the front of the body
    half_width: float
    axle: float  # m, x of the rear axle

    @classmethod
    def of(cls, car: CarConfig) -> Footprint:
        return cls(-car.length, 0.0, car.width / 2.0, -car.wheelbase)


def path_clear(
    x: FloatArray,
    y: FloatArray,
    steering: float,
    distance: float,
    body: Footprint,
    wheelbase: float,
) -> bool:
    """Whether the body, backing ``distance`` m along the arc ``steering`` gives (the rear
    axle's path), keeps ``MARGIN`` from every return (x, y) in the LiDAR frame."""
    if x.shape[0] == 0 or distance <= 0.0:
        return True
    k = math.tan(steering) / wheelbase
    s = -np.arange(PATH_STEP, distance + 1e-9, PATH_STEP)  # negative: backwards
    heading = k * s
    # The rear axle's position after driving s along a circle of curvature k (straight
    # when k is ~0), in the frame of the rear axle now.
    if abs(k) < 1e-6:
        px, py = s, np.zeros_like(s)
    else:
        px, py = np.sin(heading) / k, (1.0 - np.cos(heading)) / k
    c, sn = np.cos(heading)[:, None], np.sin(heading)[:, None]
    dx = (x - body.axle)[None, :] - px[:, None]
    dy = y[None, :] - py[:, None]
    u = c * dx + sn * dy + body.axle  # back in a LiDAR frame, at each pose
    v = -sn * dx + c * dy
    inside = (
        (u >= body.rear - MARGIN)
        & (u <= body.front + MARGIN)
        & (np.abs(v) <= body.half_width + MARGIN)
    )
    return not bool(inside.any())


class Recovery:
    """When to back off, and how; one per driver (it remembers the last stop)."""

    def __init__(self, car: CarConfig) -> None:
        self._car = car
        self._body = Footprint.of(car)
        self._moved_at = -math.inf
        self._still_since: float | None = None
        self._until = -math.inf
        self._steering = 0.0
        self._last: float | None = None
        self._credit = 0.0
        self._forward = 0.0
        self._open_since: float | None = None
        self.attempts = 0
        """Back-offs since the car last drove ``PROGRESS_M`` on."""

    def reset(self) -> None:
        self._moved_at, self._still_since, self._until = -math.inf, None, -math.inf
        self._last, self._credit, self._forward, self.attempts = None, 0.0, 0.0, 0
        self._open_since = None

    def _travel(self, stamp: float, speed: float) -> None:
        """Earn credit driving forward, spend it backing; forward progress ends a streak."""
        dt = 0.0 if self._last is None else min(max(stamp - self._last, 0.0), MAX_DT)
        self._last = stamp
        moved = speed * dt
        if moved > 0.0:
            self._credit = min(REACH, self._credit + moved)
            self._forward += moved
            if self._forward >= PROGRESS_M:
                self.attempts = 0
        elif moved < 0.0:
            self._credit = max(0.0, self._credit + moved)

    def step(
        self,
        stamp: float,
        speed: float,
        wanted: DriveRequest,
        target_y: float,
        x: FloatArray,
        y: FloatArray,
    ) -> DriveRequest | None:
        """The request backing off, or ``None`` to drive as ``wanted``. ``speed`` is the
        car's signed speed, ``x, y`` the returns that count as solid (LiDAR frame)."""
        if abs(speed) > MOVING:
            self._moved_at = stamp
        self._travel(stamp, speed)
        if stamp < self._until:
            left = min((self._until - stamp) * BACK_SPEED, self._credit)
            if left > 0.0 and path_clear(
                x, y, self._steering, left, self._body, self._car.wheelbase
            ):
                return self._request(stamp, wanted)
            self._until = -math.inf  # something came into the way, or the credit ran out
            return None
        # A standing car whose planner creeps it toward the block (the free-distance floor,
        # a few cm from it) is stopped as much as one asked for 0: scans asking 0 and
        # scans asking the creep alternate, and the car does not move between them.
        creeping = wanted.limited_by is SpeedLimit.FREE_DISTANCE
        stopped = (
            (wanted.speed < STILL or creeping)
            and abs(speed) < STILL
            and wanted.limited_by in STOP_CAUSES
        )
        if abs(speed) >= STILL:
            self._open_since = None  # a later stand starts its wait afresh
        elif self.attempts >= MAX_ATTEMPTS:
            self._still_since = None
            if stopped:
                self._open_since = None
                return self._stuck(stamp, wanted)
            if self._open_since is None:
                self._open_since = stamp
            if stamp - self._open_since < WAIT_S:
                return self._stuck(stamp, wanted)
            return None  # open long enough: the car drives on, and may earn its tries back
        blocked = stopped and stamp - self._moved_at <= ARMED_S
        if not blocked:
            self._still_since = None
            return None
        if self._still_since is None:
            self._still_since = stamp
        if stamp - self._still_since < WAIT_S:
            return None
        reach = min(REACH, self._credit)
        if reach < MIN_BACK:
            return None  # no ground just driven across to back over
        lock = math.copysign(self._car.max_steering_angle, target_y)
        for steering in (-lock, 0.0):  # nose toward the target's side, else straight back
            if path_clear(x, y, steering, reach, self._body, self._car.wheelbase):
                self._steering, self._still_since = steering, None
                self._until = stamp + reach / BACK_SPEED
                self.attempts += 1
                self._forward = 0.0
                return self._request(stamp, wanted)
        return None

    def _info(self) -> dict[str, object]:
        return {"steering": self._steering, "until": self._until, "attempts": self.attempts}

    def _request(self, stamp: float, wanted: DriveRequest) -> DriveRequest:
        debug = {**wanted.debug, "recovery": self._info()}
        return DriveRequest(
            -BACK_SPEED, self._steering, stamp, -BACK_SPEED, SpeedLimit.RECOVERY, debug
        )

    def _stuck(self, stamp: float, wanted: DriveRequest) -> DriveRequest:
        """Standing for good before the block: the tries are used up."""
        debug = {**wanted.debug, "recovery": {**self._info(), "stuck": True}}
        return DriveRequest(0.0, wanted.steering, stamp, 0.0, SpeedLimit.STUCK, debug)
