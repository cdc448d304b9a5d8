"""The live grip estimate: how much friction the floor gives, from how the car turns.

Every scan, the scan matching (:class:`~carctl.pipeline.scanodometry.ScanOdometry`, no map
needed) gives the car's speed and yaw rate over the last 0.2 s; the commanded steering
over the same window (shifted by the actuation delay) and the car's understeer gradient
say what the yaw rate should have been. When the car asks for real lateral acceleration
and turns 15 % less than asked (the front slides) or 15 % more (the rear does), the tyres
are at their limit: the friction they give is the most acceleration the slide reached,
lateral and longitudinal combined, over g (its turn-in and unwinding show less); a yaw
rate off the steering's at a lateral acceleration below 2 m/s² is the prediction's error,
not a slide. When they turn as asked, that acceleration is a lower bound. With nothing to
go on for a while, the estimate creeps back up (the floor may have dried), and the next
slide corrects it.

With ``adapt_friction`` the driver's ``dynamic_friction`` is replaced by the estimate —
bounded by ``grip_min`` and by the configured value (``grip_max`` with
``adapt_friction_above``), and rate-limited (``grip_rate_down`` falling, ``grip_rate_up``
rising) — so a driver told 0.9 on a 0.7 floor slows to the floor within its first slide.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from carctl.config import CarConfig, TyreConfig
from carctl.messages import Scan
from carctl.params import GripParams, LiveParams
from carctl.pipeline.scanodometry import RateWindow, ScanOdometry

G = 9.81
WINDOW = 0.2  # s the measured and the commanded motion are averaged over
MIN_LATERAL = 2.0  # m/s²: below this the tyres are far from their limit (no evidence)
MIN_SPEED = 0.8  # m/s
SLIDE = 0.15  # yaw rate off the steering's by this share: the tyres slide
FALL_TIME = 0.1  # s: how fast the estimate follows a slide (0.25 left a 0.5 floor read 0.8)
QUIET = 3.0  # s without a slide before the estimate creeps back up
STEADY = 0.01  # rad (+ 10 % of the angle): steering steadier than this over the window
PERSIST = 3  # scans in a row off the steering before it counts as a slide


def understeer_gradient(car: CarConfig, tyres: TyreConfig) -> float:
    """rad of extra steering per m/s² of lateral acceleration, from the tyres' cornering
    stiffnesses (single-track model in its linear range)."""
    lf = car.cg_to_front_axle
    lr = car.wheelbase - lf
    fz_f = car.mass * G * lr / car.wheelbase
    fz_r = car.mass * G * lf / car.wheelbase
    c_f = tyres.cornering_stiffness_front * fz_f
    c_r = tyres.cornering_stiffness_rear * fz_r
    return car.mass / car.wheelbase * (lr / c_f - lf / c_r)


@dataclass(frozen=True)
class GripReading:
    """One scan's estimate, for the driver, the HUD and the tests."""

    estimate: float  # μ the floor seems to give
    used: float  # μ the driver is given (the configured one unless adapting)
    adapting: bool
    evidence: str  # "slide", "grip" or "" (nothing to go on this scan)
    lateral: float  # m/s² the car reached (measured)
    ratio: float  # measured / predicted yaw rate (nan without evidence)


class GripEstimator:
    """The estimate from measured and commanded motion; pure arithmetic (tests feed it)."""

    def __init__(self, car: CarConfig, tyres: TyreConfig, delay: float = 0.04) -> None:
        self.car = car
        self.gradient = understeer_gradient(car, tyres)
        self.delay = delay
        self.estimate: float | None = None
        self.used: float | None = None
        self._steering: deque[tuple[float, float]] = deque()
        self._speeds: deque[tuple[float, float]] = deque()
        self._last: float | None = None
        self._last_slide = -math.inf
        self._off = 0  # scans in a row with the yaw rate off the steering's
        self._peak = 0.0  # the most the car reached (in g) over those scans

    def predicted_yaw_rate(self, speed: float, steering: float) -> float:
        """Yaw rate the steering asks at ``speed`` (linear single track, steady state)."""
        base = self.car.wheelbase
        return speed * math.tan(steering) / (base + self.gradient * speed * speed)

    def _mean_steering(self, now: float) -> float | None:
        """The commanded steering over the window the wheels acted on it, if it was
        steady there (a steady state is what the prediction is for)."""
        lo, hi = now - WINDOW - self.delay, now - self.delay
        values = [d for t, d in self._steering if lo <= t <= hi]
        if not values:
            return None
        mean = sum(values) / len(values)
        if max(values) - min(values) > STEADY + 0.1 * abs(mean):
            return None
        return mean

    def _longitudinal(self) -> float:
        if len(self._speeds) < 2:
            return 0.0
        (t0, v0), (t1, v1) = self._speeds[0], self._speeds[-1]
        return (v1 - v0) / (t1 - t0) if t1 > t0 else 0.0

    def update(
        self,
        now: float,
        motion: tuple[float, float] | None,
        steering: float,
        configured: float,
        p: GripParams,
    ) -> GripReading:
        """One scan: ``motion`` = (speed, yaw rate) measured over the last window (None when
        the scan matching has nothing), ``steering`` the last commanded angle."""
        dt = 0.0 if self._last is None else max(0.0, min(0.2, now - self._last))
        self._last = now
        self._steering.append((now, steering))
        while self._steering and self._steering[0][0] < now - WINDOW - self.delay - 0.1:
            self._steering.popleft()
        estimate = configured if self.estimate is None else self.estimate
        evidence, lateral, ratio = "", 0.0, math.nan
        mean = self._mean_steering(now)
        if motion is not None:
            self._speeds.append((now, motion[0]))
            while self._speeds and self._speeds[0][0] < now - WINDOW:
                self._speeds.popleft()
        if motion is not None and mean is not None and motion[0] >= MIN_SPEED:
            speed, yaw_rate = motion
            predicted = self.predicted_yaw_rate(speed, mean)
            lateral = abs(speed * yaw_rate)
            if abs(speed * predicted) >= MIN_LATERAL:
                ratio = yaw_rate / predicted
                along = min(abs(self._longitudinal()), configured * G)
                reached = math.hypot(lateral, along) / G
                # Off the steering's yaw rate at a lateral acceleration no tyre is near its
                # limit at is the prediction's error (a transient), not a slide.
                off = abs(ratio - 1.0) > SLIDE and lateral >= MIN_LATERAL
                self._off = self._off + 1 if off else 0
                # The most a slide has reached so far: the tyres gave at least that, and
                # its start or end (the car turning in or unwinding) shows less.
                self._peak = max(self._peak, reached) if self._off else 0.0
                if self._off >= PERSIST:
                    evidence = "slide"
                    self._last_slide = now
                    estimate += (self._peak - estimate) * min(1.0, dt / FALL_TIME)
                elif self._off == 0:
                    evidence = "grip"
                    estimate = max(estimate, reached)
            else:
                self._off = 0
                self._peak = 0.0
        else:
            self._off = 0
            self._peak = 0.0
        cap = p.grip_max if p.adapt_friction_above else configured
        if evidence != "slide" and now - self._last_slide >= QUIET:
            estimate = min(max(estimate, cap), estimate + p.grip_rate_up * dt)
        self.estimate = max(p.grip_min, min(estimate, max(cap, p.grip_max)))
        target = max(p.grip_min, min(self.estimate, cap))
        if self.used is None:
            self.used = configured
        step = target - self.used
        step = max(-p.grip_rate_down * dt, min(p.grip_rate_up * dt, step))
        self.used = max(p.grip_min, min(cap, self.used + step))
        used = self.used if p.adapt_friction else configured
        return GripReading(self.estimate, used, p.adapt_friction, evidence, lateral, ratio)


def with_friction(params: LiveParams, mu: float) -> LiveParams:
    """``params`` with the driver's ``dynamic_friction`` replaced."""
    general = params.general.model_copy(update={"dynamic_friction": mu})
    return params.model_copy(update={"general": general})


class GripMonitor:
    """Scan matching plus the estimator, for the car's core: one call per scan."""

    def __init__(self, car: CarConfig, tyres: TyreConfig, delay: float) -> None:
        self.odometry = ScanOdometry()
        self.window = RateWindow(WINDOW)
        self.estimator = GripEstimator(car, tyres, delay)
        self.last: GripReading | None = None

    def update(self, scan: Scan, steering: float, configured: float, p: GripParams) -> GripReading:
        fix = self.odometry.update(scan)
        self.window.add(fix)
        reading = self.estimator.update(scan.stamp, self.window.rates(), steering, configured, p)
        self.last = reading
        return reading
