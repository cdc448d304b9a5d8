"""The racing layer: tracking and behaviour on top of whatever driver runs.

With ``racing.enabled`` the per-scan step (:class:`carctl.pipeline.step.ScanStepper`)
hands each scan to :meth:`RacingLayer.step` instead of the driver: the layer tracks the
objects in the scan, asks a guidable driver for its line (:meth:`GuidedDriver.plan`),
decides (:func:`carctl.pipeline.racing.behaviour.decide`) and lets the driver drive with
the guidance. A driver that cannot be guided (disparity, WF2, the learned ones) still
follows: the layer caps its speed behind a car ahead on a straight line, and never
passes.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from carctl.config import CarConfig
from carctl.messages import RACING_LIMITS, DriveRequest, Scan
from carctl.params import LiveParams
from carctl.pipeline.base import Driver, VehicleEstimate
from carctl.pipeline.guidance import Guidance, GuidedDriver, LineAhead
from carctl.pipeline.racing.behaviour import (
    CarSize,
    Decision,
    Mode,
    RacingState,
    Rival,
    Scene,
    decide,
    rivals_on,
)
from carctl.pipeline.racing.opponents import OpponentTracker, Seen
from carctl.pipeline.timing import NULL_PROBE, Probe

STRAIGHT_AHEAD = 12.0  # m of straight line assumed for a driver without a line of its own
MAX_SHOWN = 8  # tracks handed to the HUD


@dataclass(frozen=True)
class RacingView:
    """What the racing layer decided on a scan, for the HUD (kept by reference in the
    request's debug: it is turned into JSON only when someone watches)."""

    mode: Mode
    side: int
    offset: float
    gap: float
    time_gap: float
    set_time_gap: float
    leader: int
    why: str
    tracks: tuple[Seen, ...]
    rivals: tuple[Rival, ...] = ()
    s: float = 0.0  # ours along the line
    d: float = 0.0  # … and across it


def straight_line(width: float) -> LineAhead:
    """A straight line ahead with no room beside it: following only."""
    s = np.linspace(0.0, STRAIGHT_AHEAD, 25)
    zero = np.zeros_like(s)
    return LineAhead(s, zero, s, zero + width, zero + width, np.full_like(s, math.inf))


class RacingLayer:
    """Tracks, the state machine's state, and the step around the driver."""

    def __init__(self, car: CarConfig, mount_x: float) -> None:
        self.car = car
        self.size = CarSize(car.length, car.width)
        self.tracker = OpponentTracker(car, mount_x)
        self.state = RacingState()
        self.decision: Decision | None = None
        self.scene: Scene | None = None
        self.probe: Probe = NULL_PROBE
        self._stamp: float | None = None
        self.pace = math.inf  # the driver's own speed on the last scan, without our cap
        self._guided: tuple[Driver, GuidedDriver | None] | None = None

    def _as_guided(self, driver: Driver) -> GuidedDriver | None:
        """``driver`` if it can be guided, asked once per driver: a runtime protocol check
        walks the protocol's members and costs tens of microseconds per scan."""
        if self._guided is None or self._guided[0] is not driver:
            self._guided = (driver, driver if isinstance(driver, GuidedDriver) else None)
        return self._guided[1]

    def reset(self) -> None:
        self.tracker.reset()
        self.state.reset()
        self.decision = None
        self._stamp = None
        self.pace = math.inf

    def step(
        self, driver: Driver, scan: Scan, params: LiveParams, est: VehicleEstimate
    ) -> DriveRequest:
        seen = self.tracker.update(scan, est)
        self.probe.mark("tracking")
        dt = 0.0 if self._stamp is None else max(0.0, scan.stamp - self._stamp)
        self._stamp = scan.stamp
        speed = est.measured_speed if est.measured_speed is not None else est.speed
        guided = self._as_guided(driver)
        # The driver sees the track without the cars this layer takes care of: WF5 traced
        # its centre around a car ahead, its wall circles bent toward it.
        hidden = without_beams(scan, self.tracker.moving_beams())
        line = guided.plan(hidden, params, est) if guided is not None else None
        self.probe.mark("plan")
        p = params.racing
        line_seen = line is not None and line.x.shape[0] >= 2
        if line is None or not line_seen:
            line = straight_line(self.size.width / 2.0)
            p = p.model_copy(update={"allow_pass": False})
        s0, d0 = line.project(0.0, 0.0)
        mu = params.general.dynamic_friction
        rivals = rivals_on(line, seen)
        scene = Scene(
            line,
            rivals,
            max(0.0, speed),
            s0,
            d0,
            mu,
            dt,
            scan.stamp,
            self.pace,
            est.steering,
            line_seen,
        )
        decision = decide(scene, self.state, self.size, p)
        self.decision = decision
        self.scene = scene
        self.probe.mark("behaviour")
        if guided is not None:
            request = guided.drive(decision.guidance)
        else:
            request = _capped(driver.step(hidden, params, est), decision.guidance)
        self.pace = own_speed(request)
        return self._with_view(request, decision, seen, params)

    def _with_view(
        self, request: DriveRequest, decision: Decision, seen: list[Seen], params: LiveParams
    ) -> DriveRequest:
        st = self.state
        view = RacingView(
            st.mode,
            st.side,
            st.offset,
            decision.gap,
            decision.time_gap,
            params.racing.time_gap,
            decision.leader.id if decision.leader is not None else 0,
            st.why,
            tuple(seen[:MAX_SHOWN]),
            tuple(self.scene.rivals[:MAX_SHOWN]) if self.scene is not None else (),
            self.scene.s if self.scene is not None else 0.0,
            self.scene.d if self.scene is not None else 0.0,
        )
        debug: dict[str, Any] = {**request.debug, "racing": view}
        return dataclasses.replace(request, debug=debug)


def own_speed(request: DriveRequest) -> float:
    """What the driver asked for before the layer capped it: its named speed terms (WF5's)
    without ours, else its request when we did not cap it."""
    terms = request.debug.get("speed_terms")
    if isinstance(terms, dict) and any(k in RACING_LIMITS for k in terms):
        own = [float(v) for k, v in terms.items() if k not in RACING_LIMITS]
        return min(own) if own else math.inf
    if request.limited_by in RACING_LIMITS:
        return math.inf
    return request.speed


def without_beams(scan: Scan, beams: list[tuple[int, int]], pad: int = 1) -> Scan:
    """``scan`` with the returns of ``beams`` (and ``pad`` beams either side: the edge of a
    body mixes with what is behind it) taken out as no echo."""
    if not beams:
        return scan
    ranges = scan.ranges.copy()
    for first, last in beams:
        ranges[max(0, first - pad) : last + pad] = np.inf
    return dataclasses.replace(scan, ranges=ranges)


def _capped(request: DriveRequest, guidance: Guidance) -> DriveRequest:
    if guidance.speed_cap >= request.speed:
        return request
    cap = guidance.speed_cap
    return dataclasses.replace(request, speed=cap, speed_limit=cap, limited_by=guidance.reason)
