"""Tracking the raceline at the friction limit: pure pursuit on the car's course, turned
into steering through the car's steady-state handling (ETH's MAP idea), and a speed
request that leads the VESC's speed loop by the profile's own acceleration.

* The pose is carried forward by the delay between the scan and the wheels acting.
* At the limit the body points into the turn: its velocity lies the steady-state body slip
  β(v, κ) off its heading (:mod:`carctl.pipeline.race.handling`). Pure pursuit's arc is
  drawn from the velocity, not the nose, to the point l_d = clip(base + gain · v) ahead
  along the line; aimed with the nose, it settles about l_d · β outside the line.
* The arc's curvature κ is an acceleration v²κ the tyres must give: the steering is the
  steady-state angle of that turn (kinematic L·κ plus the front's slip less the rear's,
  which grow steeply near the front's limit), with κ bounded so that v²κ stays within
  ``lateral_share`` of μ g.
* The VESC's speed loop pulls at ``loop_gain`` × (request − speed): requesting the plan's
  speed plus its acceleration / gain at the predicted point makes the loop give the
  planned acceleration when the car is on the plan. The request is bounded so the loop
  never asks more longitudinal force than the tyres' grip table leaves beside the turn.
* That bound is taken from the speed the car will have when the request acts (the
  wheel speed carried forward by the delay at the acceleration last asked), not the
  speed measured: a car gaining 5 m/s² is 0.25 m/s faster 50 ms on, and a bound on the
  measured speed let the loop give barely 60 % of the room out of every corner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from carctl.messages import FloatArray
from carctl.pipeline.race import se2
from carctl.pipeline.race.handling import GripTable, Handling
from carctl.pipeline.race.raceline import Raceline
from carctl.pipeline.race.yaw import YawObserver

G = 9.81

ACCEL_SMOOTHING = 0.3
"""Share of the newly asked longitudinal acceleration taken into its estimate per scan."""

ACCEL_WEIGHT = 0.5
"""Share of that estimate the steady-state lookup takes."""

SEARCH_BACK = 40
SEARCH_AHEAD = 200
"""Points around the last nearest point searched for the new one (a lap's search is slow
and may jump to a neighbouring part of the track)."""


@dataclass(frozen=True)
class PursuitGains:
    lookahead_base: float = 0.4  # m
    lookahead_gain: float = 0.18  # s: m of look-ahead per m/s
    lookahead_min: float = 0.5  # m
    lookahead_max: float = 3.0  # m
    delay: float = 0.05  # s from the scan to the wheels acting
    speed_scale: float = 1.0
    lateral_share: float = 0.92  # of μ g the pursuit arc may ask sideways
    loop_gain: float = 12.0  # 1/s, the VESC's speed loop
    speed_lead: float = 0.175  # s: the request is the plan's speed this far ahead
    brake_lead: float = 0.15  # s: or this far, when that is slower (braking starts early)
    # Both leads count from the pose carried forward by ``delay``. The request is the
    # slower of the two points, so braking starts max(speed_lead, brake_lead) before the
    # plan's and the acceleration leads by the shorter one. Seed track, seed 0, laps 3-4
    # (with the acting-speed bound and the 0.99 limit): 0.2 s 16.30 s, 0.175 s 16.22 s,
    # 0.15 s 16.14 s but an e-stop trip every lap with dynamic_friction 15 % above the
    # floor's (0.175 s: none); 0.1 s braked too late for the e-stop's caps and crashed.
    hold_share: float = 1.25  # of the resistances' speed loss the request adds back
    yaw_damping: float = 0.06  # rad of steering per rad/s of yaw rate beyond the arc's


@dataclass(frozen=True)
class Command:
    steering: float
    speed: float  # the request
    index: int  # nearest raceline point to the (predicted) car
    lateral_error: float  # m, left of the line positive
    heading_error: float  # rad, of the course (heading + body slip) to the line's
    lookahead: float
    body_slip: float  # rad, the steady-state slip the course was taken with
    planned_speed: float  # m/s at the index, scaled
    arc: float  # 1/m, the pursuit arc's curvature
    a_long: float  # m/s², the tyres' longitudinal acceleration the request asks
    acting_speed: float  # m/s, the predicted wheel speed when the request acts


class Tracker:
    """Follows one raceline; remembers where on it the car was."""

    def __init__(self, line: Raceline, wheelbase: float) -> None:
        self.line = line
        self.wheelbase = wheelbase
        self._index = -1
        t = np.roll(line.path, -1, axis=0) - np.roll(line.path, 1, axis=0)
        self._heading = np.arctan2(t[:, 1], t[:, 0])
        self._a_long = 0.0  # m/s², the tyres' longitudinal acceleration last asked
        self._net = 0.0  # m/s², the car's acceleration the last request sent asks
        self.yaw = YawObserver()
        self._scale = 1.0

    def reset(self) -> None:
        self._index = -1
        self._a_long = 0.0
        self._net = 0.0
        self.yaw.reset()

    def nearest(self, x: float, y: float) -> int:
        path = self.line.path
        n = len(path)
        if self._index < 0:
            idx = np.arange(n)
        else:
            idx = (self._index + np.arange(-SEARCH_BACK, SEARCH_AHEAD)) % n
        d = path[idx] - np.array([x, y])
        k = int(idx[int(np.argmin(np.einsum("ij,ij->i", d, d)))])
        return k

    def locate(self, x: float, y: float) -> tuple[int, float, float]:
        """Nearest point, lateral offset (m, left +) and the line's heading there."""
        k = self.nearest(x, y)
        h = float(self._heading[k])
        d = np.array([x, y]) - self.line.path[k]
        lateral = float(-math.sin(h) * d[0] + math.cos(h) * d[1])
        return k, lateral, h

    def command(
        self,
        car_pose: FloatArray,
        speed: float,
        handling: Handling,
        grip: GripTable,
        gains: PursuitGains,
        stamp: float,
    ) -> Command:
        """Steering and speed request for the car (centre of mass) at ``car_pose`` moving
        at ``speed`` (the wheel speed); ``grip`` bounds the longitudinal acceleration the
        request may ask beside the turn (the whole circle: a car behind its plan may
        brake harder than planned to catch up)."""
        line = self.line
        n = len(line.path)
        v = max(speed, 0.5)
        acting = max(0.0, speed + gains.delay * self._net)
        here = self.nearest(float(car_pose[0]), float(car_pose[1]))
        self.yaw.advance(stamp, v, handling, ACCEL_WEIGHT * self._a_long)
        self.yaw.measure(stamp, float(car_pose[2]))
        # Braking unloads the rear (less understeer, more body slip): the tyres' longitudinal
        # acceleration is the speed loop's, as last asked.
        slip = handling.steady(v, float(line.kappa[here]), ACCEL_WEIGHT * self._a_long).body_slip
        ahead = _predict(car_pose, v, float(line.kappa[here]), slip, gains.delay)
        k, lateral, h = self.locate(float(ahead[0]), float(ahead[1]))
        self._index = k
        course = float(ahead[2]) + slip
        ld = min(
            gains.lookahead_max,
            max(gains.lookahead_min, gains.lookahead_base + gains.lookahead_gain * v),
        )
        target = line.path[(k + round(ld / line.ds)) % n]
        c, s = math.cos(course), math.sin(course)
        dx, dy = float(target[0] - ahead[0]), float(target[1] - ahead[1])
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        dist = max(math.hypot(lx, ly), 1e-3)
        kappa = 2.0 * ly / (dist * dist)  # = 2 sin(α) / dist
        bound = gains.lateral_share * handling.mu * G / (v * v)
        kappa = max(-bound, min(bound, kappa))
        v_plan = float(line.v[k]) * gains.speed_scale
        self._scale = gains.speed_scale
        request = self._speed_request(k, v, v_plan, handling, gains)
        # No more driving or braking than the tyres have beside the turn the car is asked
        # to make (the arc's, where it is tighter than the line's).
        turn = max(abs(float(line.kappa[k])), abs(kappa))
        request = self.within_grip(request, acting, grip, gains.loop_gain, turn)
        # The tyres' longitudinal acceleration the loop will give, smoothed: braking moves
        # load off the rear, which changes the body slip and the steering a turn takes.
        asked = gains.loop_gain * (request - max(acting, 0.5))
        self._a_long += ACCEL_SMOOTHING * (asked - self._a_long)
        drive, brake = grip.room(v * v * kappa, v)
        a_long = ACCEL_WEIGHT * max(-brake, min(drive, self._a_long))
        steering = handling.steady(v, kappa, a_long).steering
        # Near the limit the yaw overshoots a steering change: damp it on the yaw rate.
        steering -= gains.yaw_damping * (self.yaw.r - v * kappa)
        self.yaw.command(stamp, steering)
        heading_error = se2.wrap(course - h)
        self.sent(request, acting, handling, gains.loop_gain)
        return Command(
            steering,
            request,
            k,
            lateral,
            heading_error,
            ld,
            slip,
            v_plan,
            kappa,
            self._a_long,
            acting,
        )

    def _speed_request(
        self, k: int, v: float, v_plan: float, handling: Handling, gains: PursuitGains
    ) -> float:
        """The plan's speed a lead ahead (the lower of the speed and the braking lead), plus
        what the speed loop needs to hold it against drag, rolling and cornering drag."""
        line = self.line
        n = len(line.path)
        lead = (k + round(v * gains.speed_lead / line.ds)) % n
        early = (k + round(v * gains.brake_lead / line.ds)) % n
        request = min(float(line.v[lead]), float(line.v[early])) * gains.speed_scale
        a_lat = v_plan * v_plan * abs(float(line.kappa[k]))
        hold = handling.tyre_accel(0.0, v_plan) + handling.cornering_drag(a_lat)
        return request + gains.hold_share * hold / gains.loop_gain

    def sent(self, request: float, acting: float, handling: Handling, loop_gain: float) -> None:
        """Remember the request that went out (after any later cap), acting on a car at
        ``acting`` m/s: the acceleration it asks carries the next scan's speed forward."""
        a_tyre = loop_gain * (request - acting)
        self._net = a_tyre - handling.tyre_accel(0.0, acting) if acting > 0.05 else a_tyre

    def within_grip(
        self,
        request: float,
        speed: float,
        grip: GripTable,
        loop_gain: float,
        kappa: float | None = None,
    ) -> float:
        """``request`` bounded so the speed loop (``loop_gain`` × (request − speed)) asks no
        more driving than ``grip`` allows beside a turn of ``kappa`` (the line's here when
        not given), and no more braking than it allows at the planned speed in the line's
        turn: a car too fast for the turn must still slow down (the room at its own speed
        would be none, and it would run wide)."""
        v = max(speed, 0.5)
        k = max(self._index, 0)
        line_turn = abs(float(self.line.kappa[k]))
        turn = line_turn if kappa is None else abs(kappa)
        accel, _ = grip.room(v * v * turn, v)
        v_brake = min(v, float(self.line.v[k]) * self._scale)
        _, brake = grip.room(v_brake * v_brake * line_turn, v_brake)
        return max(v - brake / loop_gain, min(v + accel / loop_gain, request))


def planned_requests(line: Raceline, scale: float, gains: PursuitGains) -> FloatArray:
    """The speed request at each point of ``line`` for a car on its plan: the plan's speed
    ``speed_lead`` ahead, so the speed loop, pulling at ``loop_gain`` × (request − speed),
    gives about the plan's acceleration (a lead of 1 / gain) and the control step's ramp
    follows a request that changes smoothly; a slow-down ``brake_lead`` ahead is asked for
    already (the command must first come down from accelerating)."""
    v = line.v * scale
    n = len(v)
    idx = np.arange(n)
    lead = (idx + np.round(v * gains.speed_lead / line.ds).astype(np.int64)) % n
    early = (idx + np.round(v * gains.brake_lead / line.ds).astype(np.int64)) % n
    out: FloatArray = np.minimum(v[lead], v[early])
    return out


def _predict(pose: FloatArray, speed: float, kappa: float, slip: float, dt: float) -> FloatArray:
    """The pose ``dt`` on, moving at ``speed`` along the course (heading + slip) on an arc
    of curvature ``kappa``."""
    dtheta = speed * kappa * dt
    dist = speed * dt
    course = float(pose[2]) + slip + 0.5 * dtheta
    return se2.pose(
        float(pose[0]) + dist * math.cos(course),
        float(pose[1]) + dist * math.sin(course),
        se2.wrap(float(pose[2]) + dtheta),
    )
