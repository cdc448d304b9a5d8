"""The calibration drive: a scripted sequence that shows ``carctl sysid`` every constant.

In order: a slow straight roll, over which the scan matching measures how fast the car
really goes per m/s the wheels report (the ERPM gain's error, so that every later speed is
a true one); full throttle without the acceleration ramp (the motor's own limit shows) to
the straight's speed; a light, then a firmer brake current (two currents tell the brakes
from rolling resistance and drag; a current below the tyres' limit shows the brakes);
steady circles to the left at rising speed, with a steering step on every other circle,
until the front or the rear slides (the yaw rate falls short of what the steering asks,
or exceeds it, or the lateral acceleration stops growing); braking in that turn harder
than the tyres can (load moves to the front: the rear reaches its limit and its grip
shows); the same to the right.

It is a driver like any other, so the supervisor stays in charge: the dead-man, the
emergency stop and every fault brake the car, and the command that runs it
(``carctl calibrate``, ``carctl sim --calibrate``) ends the drive then. Its own hard
limits: it never asks for more than ``calib_max_speed``; it ends the drive (braking)
when the car runs 0.5 m/s faster than that, when it has gone ``calib_max_distance``, when
the path ahead is not free for the stopping distance plus ``calib_free_ahead``, or when
the scan matching that watches for a slide is lost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from carctl.config import CarConfig
from carctl.messages import DriveRequest, FloatArray, Scan, SpeedLimit
from carctl.params import CalibrationParams, LiveParams
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.scanodometry import RateWindow, ScanOdometry

SETTLE = 0.5  # s standing before the drive and between its parts
ROLL_STEADY = 0.8  # s of steady rolling over which the speed scale is measured
ROLL_MAX = 4.0  # s: the roll ends by then
STRAIGHT_HOLD = 0.8  # s at the straight's speed once reached (within 5 %)
STRAIGHT_MAX = 4.0  # s: the straight ends by then whatever the speed
LIGHT_BRAKE = 2.0  # s at a quarter of calib_brake_current before the full current
STEP_SIZE = 0.2  # rad taken off the circle's steering for a step
STEP_TIME = 0.35  # s each half of the step
MEASURE = 0.7  # s at the end of a circle's hold over which its yaw rate is averaged
STOPPED = 0.05  # m/s: the wheels count as stopped
OVER_SPEED = 0.5  # m/s above calib_max_speed that ends the drive
LOST_FOR = 0.5  # s without trusted scan matching that ends the drive
RATE_WINDOW = 0.2  # s over which the scan matching's speed and yaw rate are averaged
OVER_FOR = 0.1  # s the car must run too fast before the speed limit ends the drive
BRAKE_ASSUMED = 3.0  # m/s²: braking assumed for the free distance ahead (conservative)
SCALE_RANGE = (0.6, 1.6)  # a measured speed scale outside this is a fault, not a car
MAX_TRIM = 0.1  # rad: a steering trim beyond this is a fault
UNDERSTEER_SLIDE = 0.75  # measured / kinematic yaw rate below this: the front slides
OVERSTEER_SLIDE = 1.25  # above this: the rear slides
RATIO_DROP = 0.1  # … or that ratio this far from the first circle's
PLATEAU = 0.4  # share of the expected rise of lateral acceleration below which it stalls
# Brake current in the turn, in calib_brake_currents: more than the tyres give, so the
# load moved to the front brings the rear to its limit too. At 1.5 a drawn car of the
# sysid benchmark (seed 7) had its rear there for 0.05 s, at 2.5 for 0.63 s; another
# (seed 8, rear grip 1.55 times the front) never got there at 1.5.
TURN_BRAKE = 2.5


class Phase(StrEnum):
    SETTLE = "settle"
    ROLL = "roll"
    STRAIGHT = "straight"
    BRAKE = "brake"
    CIRCLES = "circles"
    BRAKE_IN_TURN = "brake in turn"
    DONE = "done"


PLAN: tuple[tuple[Phase, int], ...] = (
    (Phase.SETTLE, 0),
    (Phase.ROLL, 0),
    (Phase.STRAIGHT, 0),
    (Phase.BRAKE, 0),
    (Phase.SETTLE, 0),
    (Phase.CIRCLES, 1),
    (Phase.BRAKE_IN_TURN, 1),
    (Phase.SETTLE, 0),
    (Phase.CIRCLES, -1),
    (Phase.BRAKE_IN_TURN, -1),
    (Phase.SETTLE, 0),
)
"""The drive, in order: (part, side: +1 left, -1 right)."""


@dataclass
class CircleLevel:
    """What one circle showed: its speed and yaw rate averaged over the hold's end."""

    speed: float  # true speed asked for (m/s)
    steering: float
    yaw_rate: float = 0.0
    scan_speed: float = 0.0
    samples: int = 0

    @property
    def lateral(self) -> float:
        return abs(self.scan_speed * self.yaw_rate)

    def add(self, speed: float, yaw_rate: float) -> None:
        n = self.samples
        self.scan_speed = (self.scan_speed * n + speed) / (n + 1)
        self.yaw_rate = (self.yaw_rate * n + yaw_rate) / (n + 1)
        self.samples = n + 1

    def ratio(self, wheelbase: float) -> float:
        """Measured yaw rate over what the steering asks at this speed (kinematic)."""
        kinematic = self.scan_speed * math.tan(abs(self.steering)) / wheelbase
        return abs(self.yaw_rate) / max(kinematic, 1e-6)


@dataclass
class CalibrationStatus:
    """Where the drive is, for the command line and the HUD."""

    phase: Phase = Phase.SETTLE
    side: int = 1  # +1 circles to the left, -1 to the right
    level: int = 0
    odometer: float = 0.0  # m, from the wheel speed times the speed scale
    elapsed: float = 0.0  # s since the first scan
    speed_scale: float = 1.0  # true speed per m/s the wheels report
    trim: float = 0.0  # rad the wheels turn when asked to go straight (taken off every request)
    top_speed: float = 0.0  # m/s, the fastest seen (wheels scaled, or the scans)
    finished: bool = False
    outcome: str = ""  # why the drive ended ("done" when it ran to the end)
    slides: list[str] = field(default_factory=list)  # e.g. "left: front slid at 3.30 m/s"

    @property
    def completed(self) -> bool:
        return self.finished and self.outcome == "done"


def free_distance(points: FloatArray, curvature: float, half_width: float) -> float:
    """How far the car can go along the arc of ``curvature`` (1/m, left positive) before a
    return (car-frame points) lies within ``half_width`` of it; inf when none does."""
    if len(points) == 0:
        return math.inf
    x, y = points[:, 0], points[:, 1]
    if abs(curvature) < 1e-6:
        hit = (x > 0.0) & (np.abs(y) <= half_width)
        return float(x[hit].min()) if hit.any() else math.inf
    r = 1.0 / curvature
    off = np.hypot(x, y - r) - abs(r)  # from the arc, across it
    near = np.abs(off) <= half_width
    if not near.any():
        return math.inf
    ang = np.arctan2(x, (r - y) * np.sign(r)) % (2.0 * math.pi)  # along it, from the car
    return float((ang[near] * abs(r)).min())


class CalibrationDriver:
    """The script as a :class:`~carctl.pipeline.base.Driver`; ``status`` says where it is.
    Once finished it asks only to stand still."""

    name = "calibrate"

    def __init__(self, car: CarConfig) -> None:
        self.car = car
        self.odometry = ScanOdometry()
        self.status = CalibrationStatus()
        self.levels: list[CircleLevel] = []  # this side's circles
        self.history: list[CircleLevel] = []  # every circle driven
        self._plan_index = 0
        self._t0: float | None = None
        self._last: float | None = None
        self._phase_t = 0.0
        self._since: float | None = None  # when the phase's condition began to hold
        self._scale_sum = 0.0
        self._curve_sum = 0.0
        self._scale_n = 0
        self._lost_since: float | None = None
        self._window = RateWindow(RATE_WINDOW)
        self._rate: tuple[float, float] | None = None  # scan speed, yaw rate
        self._over_since: float | None = None

    # ---- the Driver protocol ----------------------------------------------------------

    def reset(self) -> None:
        """After a driver fault: the drive is over (it does not restart mid-script)."""
        self.abort("the driver was reset after a fault")

    def abort(self, reason: str) -> None:
        """End the drive from outside (a released dead-man, a safety trip, Ctrl-C): over
        at once, so the next scan's request is already to stand (the supervisor brakes
        this tick)."""
        st = self.status
        if not st.finished:
            st.finished, st.outcome, st.phase = True, reason, Phase.DONE

    def step(self, scan: Scan, params: LiveParams, state: VehicleEstimate) -> DriveRequest:
        p = params.calibration
        now = scan.stamp
        if self._t0 is None:
            self._t0 = self._phase_t = now
        dt = 0.0 if self._last is None else max(0.0, now - self._last)
        self._last = now
        st = self.status
        st.elapsed = now - self._t0
        wheel = state.measured_speed if state.measured_speed is not None else state.speed
        self._watch_motion(scan, now)
        st.odometer += abs(wheel) * st.speed_scale * dt
        true_speed = abs(wheel) * st.speed_scale
        if self._rate is not None:
            true_speed = max(true_speed, self._rate[0])
        st.top_speed = max(st.top_speed, true_speed)
        if st.finished:
            return self._request(now, 0.0, 0.0, p)
        stop = self._limit(now, true_speed, scan, p)
        if stop:
            return self._finish(now, stop, p)
        return self._script(now, abs(wheel), p)

    # ---- limits -----------------------------------------------------------------------

    def _limit(self, now: float, speed: float, scan: Scan, p: CalibrationParams) -> str:
        if speed > p.calib_max_speed + OVER_SPEED:
            if self._over_since is None:
                self._over_since = now
            if now - self._over_since >= OVER_FOR - 1e-9:
                return f"speed limit: the car ran {speed:.2f} m/s"
        else:
            self._over_since = None
        if self.status.odometer >= p.calib_max_distance:
            return f"distance limit: {self.status.odometer:.1f} m driven"
        if self._lost_since is not None and now - self._lost_since >= LOST_FOR:
            return "scan matching lost: cannot watch for a slide"
        planned, curvature = self._planned(speed)
        if planned > STOPPED:
            need = planned * planned / (2.0 * BRAKE_ASSUMED) + p.calib_free_ahead
            free = free_distance(_points(scan), curvature, 0.5 * self.car.width + 0.05)
            if free < need:
                return f"no room: {free:.1f} m free ahead, {need:.1f} m needed"
        return ""

    def _planned(self, speed: float) -> tuple[float, float]:
        """The (true) speed and path curvature the car is on or about to be on."""
        phase = self.status.phase
        if phase in (Phase.CIRCLES, Phase.BRAKE_IN_TURN) and self.levels:
            lv = self.levels[-1]
            ahead = lv.speed if phase == Phase.CIRCLES else 0.0
            return max(ahead, speed), math.tan(lv.steering) / self.car.wheelbase
        # Straight ahead as far as the car is concerned; the scans say how it really turns.
        curvature = 0.0
        if self._rate is not None and self._rate[0] > 0.5:
            curvature = self._rate[1] / self._rate[0]
        if phase in (Phase.ROLL, Phase.STRAIGHT):
            return max(speed, 0.5), curvature
        return speed, curvature

    # ---- the script -------------------------------------------------------------------

    def _script(self, now: float, wheel: float, p: CalibrationParams) -> DriveRequest:
        st = self.status
        t = now - self._phase_t
        phase = st.phase
        if phase == Phase.SETTLE:
            if t >= SETTLE and wheel < STOPPED:
                return self._next(now, p)
            return self._request(now, 0.0, 0.0, p)
        if phase == Phase.ROLL:
            return self._roll(now, t, wheel, p)
        if phase == Phase.STRAIGHT:
            target = min(p.calib_straight_speed, p.calib_max_speed)
            if self._since is None and wheel * st.speed_scale >= 0.95 * target:
                self._since = now
            if t >= STRAIGHT_MAX or (
                self._since is not None and now - self._since >= STRAIGHT_HOLD
            ):
                return self._next(now, p)
            return self._request(now, target, 0.0, p, unramped=True)
        if phase in (Phase.BRAKE, Phase.BRAKE_IN_TURN):
            turn = phase == Phase.BRAKE_IN_TURN
            steer = self.levels[-1].steering if turn else 0.0
            amps = p.calib_brake_current * (TURN_BRAKE if turn else 1.0)
            amps = min(amps, self.car.max_brake_current)
            if not turn and t < LIGHT_BRAKE and wheel > 0.3:
                amps = 0.25 * p.calib_brake_current
            if self._stood(now, wheel):
                return self._next(now, p)
            return self._request(now, 0.0, steer, p, brake=amps)
        if phase == Phase.CIRCLES:
            return self._circle(now, t, p)
        return self._request(now, 0.0, 0.0, p)

    def _roll(self, now: float, t: float, wheel: float, p: CalibrationParams) -> DriveRequest:
        """Straight at the first circle's speed until steady, measuring the speed scale."""
        target = min(p.calib_first_speed, p.calib_max_speed)
        steady = wheel > 0.5 and abs(wheel - target) <= 0.05 * target
        if steady and self._since is None:
            self._since = now
        settled = self._since is not None and now - self._since >= 0.2  # the speed loop's
        if steady and settled and self._rate is not None and self._rate[0] > 0.3:
            self._scale_sum += self._rate[0] / wheel
            self._curve_sum += self._rate[1] / self._rate[0]
            self._scale_n += 1
        done = self._since is not None and now - self._since >= ROLL_STEADY + 0.2
        if done or t >= ROLL_MAX:
            if self._scale_n >= 10:
                scale = self._scale_sum / self._scale_n
                trim = math.atan(self._curve_sum / self._scale_n * self.car.wheelbase)
                if not SCALE_RANGE[0] <= scale <= SCALE_RANGE[1]:
                    return self._finish(now, f"implausible speed scale {scale:.2f}", p)
                if abs(trim) > MAX_TRIM:
                    return self._finish(now, f"implausible steering trim {trim:.3f} rad", p)
                self.status.speed_scale = scale
                self.status.trim = trim
            return self._next(now, p)
        return self._request(now, target, 0.0, p, scaled=False)

    def _circle(self, now: float, t: float, p: CalibrationParams) -> DriveRequest:
        st = self.status
        lv = self.levels[-1]
        hold = p.calib_hold
        if hold - MEASURE <= t < hold and self._rate is not None:
            lv.add(*self._rate)
        stepped = st.level % 2 == 1
        if t >= hold + (2.0 * STEP_TIME if stepped else 0.0):
            verdict = self._judge()
            if verdict:
                st.slides.append(verdict)
                return self._next(now, p)
            nxt = lv.speed + p.calib_speed_step
            if nxt > p.calib_max_speed + 1e-9:
                st.slides.append(f"{self._side()}: no slide up to {lv.speed:.2f} m/s")
                return self._next(now, p)
            st.level += 1
            self.levels.append(CircleLevel(nxt, lv.steering))
            self.history.append(self.levels[-1])
            self._phase_t = now
            return self._request(now, nxt, lv.steering, p)
        steer = lv.steering
        if stepped and hold <= t < hold + STEP_TIME:
            steer = lv.steering - st.side * STEP_SIZE
        return self._request(now, lv.speed, steer, p)

    def _judge(self) -> str:
        """A slide on the circle just held, described, or "" for none."""
        lv, first = self.levels[-1], self.levels[0]
        if lv.samples < 5 or lv.scan_speed < 0.3:
            return ""
        base = self.car.wheelbase
        ratio = lv.ratio(base)
        first_ratio = first.ratio(base) if first is not lv and first.samples >= 5 else ratio
        share = f"(yaw rate {ratio:.0%} of the steering's)"
        where = f"{self._side()}: "
        if ratio < UNDERSTEER_SLIDE or ratio < first_ratio - RATIO_DROP:
            return where + f"front slid at {lv.speed:.2f} m/s {share}"
        if ratio > OVERSTEER_SLIDE or ratio > first_ratio + RATIO_DROP:
            return where + f"rear slid at {lv.speed:.2f} m/s {share}"
        if len(self.levels) >= 2:
            prev = self.levels[-2]
            # What the speeds asked for should have added: a car that cannot go faster
            # round the circle any more has reached its limit too.
            expected = (lv.speed**2 - prev.speed**2) * math.tan(abs(lv.steering)) / base
            gained = lv.lateral - prev.lateral
            if prev.samples >= 5 and expected > 0.0 and gained < PLATEAU * expected:
                return where + (
                    f"lateral acceleration stalled at {lv.lateral:.2f} m/s² ({lv.speed:.2f} m/s)"
                )
        return ""

    def _side(self) -> str:
        return "left" if self.status.side > 0 else "right"

    def _next(self, now: float, p: CalibrationParams) -> DriveRequest:
        """On to the plan's next part, and its first request."""
        st = self.status
        self._plan_index += 1
        if self._plan_index >= len(PLAN):
            return self._finish(now, "done", p)
        st.phase, side = PLAN[self._plan_index]
        self._phase_t = now
        self._since = None
        if st.phase == Phase.CIRCLES:
            st.side, st.level = side, 0
            first = min(p.calib_first_speed, p.calib_max_speed)
            self.levels = [CircleLevel(first, side * p.calib_steering)]
            self.history.append(self.levels[-1])
        return self._script(now, 0.0, p)

    def _stood(self, now: float, wheel: float) -> bool:
        if wheel >= STOPPED:
            self._since = None
            return False
        if self._since is None:
            self._since = now
        return now - self._since >= 0.2

    def _finish(self, now: float, why: str, p: CalibrationParams) -> DriveRequest:
        st = self.status
        st.finished = True
        st.outcome = why
        st.phase = Phase.DONE
        return self._request(now, 0.0, 0.0, p)

    def _request(
        self,
        now: float,
        speed: float,
        steering: float,
        p: CalibrationParams,
        *,
        brake: float | None = None,
        unramped: bool = False,
        scaled: bool = True,
    ) -> DriveRequest:
        """``speed`` is a true speed: asked for in the wheels' m/s (by the speed scale)."""
        limit = p.calib_max_speed
        true = min(speed, limit)
        asked = true / self.status.speed_scale if scaled else true
        return DriveRequest(
            asked,
            steering - self.status.trim,
            now,
            speed_limit=limit,
            limited_by=SpeedLimit.CALIBRATION,
            brake_current=brake,
            unramped=unramped,
        )

    # ---- watching the motion ----------------------------------------------------------

    def _watch_motion(self, scan: Scan, now: float) -> None:
        fix = self.odometry.update(scan)
        if fix.trusted:
            self._lost_since = None
        elif self._lost_since is None:
            self._lost_since = now
        self._window.add(fix)
        self._rate = self._window.rates()


def _points(scan: Scan) -> FloatArray:
    """Every 4th valid return within 10 m, in the car frame (the LiDAR's, near enough)."""
    r = scan.ranges[::4]
    a = scan.angles[::4]
    ok = np.isfinite(r) & (r > 0.1) & (r < 10.0)
    out: FloatArray = np.column_stack((r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])))
    return out
