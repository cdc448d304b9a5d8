"""``--driver race``: map the track on a WF5 lap, then race a minimum-curvature raceline.

Phases (:class:`Phase`): MAPPING drives WF5 under the live ``mapping_speed`` cap while the
mapper tracks the LiDAR and collects nodes; once it has closed the loop, PLANNING keeps
driving WF5 and tracking while a worker thread corrects the pose graph, builds the map
and plans the raceline; RACING localises in the map at every scan and tracks the line;
LOST (untrusted pose: kidnapped, wrong map, heavy clutter) hands the wheel to WF5 at
once, under ``fallback_speed``, and relocalises by correlative search until the pose has
been trusted for a while and the car is near the line again. With
``use_obstacle_avoidance`` a box that is not in the map and stands on the line ahead hands
over to WF5's avoidance to pass it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from carctl.config import CarConfig, LidarConfig, SimConfig
from carctl.messages import DriveRequest, FloatArray, Scan, SpeedLimit
from carctl.params import LiveParams, RaceParams
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.physics import G
from carctl.pipeline.race import se2
from carctl.pipeline.race.background import Background
from carctl.pipeline.race.gridmap import WallField
from carctl.pipeline.race.localise import Confidence, Fix, Relocaliser, Window, track
from carctl.pipeline.race.mapper import Mapper, MapSnapshot
from carctl.pipeline.race.pursuit import PursuitGains, Tracker
from carctl.pipeline.race.raceline import Raceline, plan_raceline
from carctl.pipeline.race.racemap import RaceMap, build_map
from carctl.pipeline.race.scanmatch import scan_points
from carctl.pipeline.speed_profile import CarLimits
from carctl.pipeline.wf5 import Wf5Driver

SCAN_STRIDE = 4
"""Every 4th beam (270 of 1081) is matched: plenty for a pose, a quarter of the cost."""

SCAN_RANGE = 20.0
"""m: farther returns are sparse and grazing; they add little to a match."""

LOST_AFTER = 1
"""Untrusted scans in a row that make the race driver fall back: the first one (it never
drives the raceline on a pose it does not trust)."""

CONFIRM = 10
"""Trusted scans in a row before racing resumes after a fallback (0.25 s)."""

RELOCALISE_EVERY = 4
"""Scans between two correlative searches while lost."""

REJOIN_LATERAL = 0.3
REJOIN_HEADING = 0.5
"""m and rad off the line within which racing resumes."""

SPEED_PREVIEW = 0.12
"""s: a planned slow-down is requested this early (the VESC's speed loop lags about this)."""

SPEED_LOOP_GAIN = 12.0
"""1/s: how hard the VESC's speed loop pulls toward the request (the simulator's default)."""

GRIP_SHARE = 0.9
"""Share of the friction circle's longitudinal room the request may use."""

PASS_HOLD = 1.0
"""s WF5 keeps passing after the last unmapped return on the line ahead."""


class Phase(Enum):
    MAPPING = "mapping"
    PLANNING = "planning"
    RACING = "racing"
    LOST = "lost"


@dataclass(frozen=True)
class Plan:
    """A map ready to drive on: its localisation field, search and raceline."""

    race_map: RaceMap
    field: WallField
    reloc: Relocaliser
    line: Raceline
    keep_out: float
    mu: float
    correction: FloatArray | None  # tracked frame → map frame, for a freshly built map


def plan_line(race_map: RaceMap, keep_out: float, mu: float, limits: CarLimits) -> Raceline:
    return plan_raceline(race_map.corridor, keep_out, mu, limits)


def plan_from_map(race_map: RaceMap, keep_out: float, mu: float, limits: CarLimits) -> Plan:
    field = race_map.field()
    line = plan_line(race_map, keep_out, mu, limits)
    return Plan(race_map, field, Relocaliser(field), line, keep_out, mu, None)


def plan_from_snapshot(snap: MapSnapshot, keep_out: float, mu: float, limits: CarLimits) -> Plan:
    built = build_map(snap)
    plan = plan_from_map(built.race_map, keep_out, mu, limits)
    return dataclasses.replace(plan, correction=built.correction)


class RaceDriver:
    """Mapping lap, then the raceline; WF5 whenever the pose is not to be trusted."""

    name = "race"

    def __init__(
        self,
        car: CarConfig,
        race_map: RaceMap | None = None,
        *,
        mount_x: float | None = None,
        sim: SimConfig | None = None,
    ) -> None:
        self._car = car
        self._mount = se2.pose(LidarConfig().mount_x if mount_x is None else mount_x, 0.0, 0.0)
        self._limits = CarLimits.of(car, sim or SimConfig())
        self._wf5 = Wf5Driver(car)
        self._jobs: Background[Plan] = Background()
        self._replans: Background[tuple[Raceline, float, float]] = Background(lockstep_delay=1.0)
        self._mapper: Mapper | None = None if race_map is not None else Mapper()
        self._plan: Plan | None = None
        self._tracker: Tracker | None = None
        self._pose = se2.pose(0.0, 0.0, 0.0)  # LiDAR pose in the map frame
        self._stamp: float | None = None
        self._good = 0
        self._bad = 0
        self._lost_scans = 0
        self._pass_until = -math.inf
        self._last_fix: Fix | None = None
        self.phase = Phase.MAPPING
        self._preloaded = race_map

    # --- the Driver protocol -------------------------------------------------------------

    @property
    def lockstep(self) -> bool:
        return self._jobs.lockstep

    @lockstep.setter
    def lockstep(self, value: bool) -> None:
        self._jobs.lockstep = self._replans.lockstep = value

    def reset(self) -> None:
        self._wf5.reset()
        if self._tracker is not None:
            self._tracker.reset()

    def step(self, scan: Scan, params: LiveParams, state: VehicleEstimate) -> DriveRequest:
        motion = self._motion(scan.stamp, state)
        points = scan_points(scan, SCAN_STRIDE, SCAN_RANGE)
        if self._preloaded is not None:
            self._start_from_map(self._preloaded, scan.stamp, params)
            self._preloaded = None
        if self.phase in (Phase.MAPPING, Phase.PLANNING):
            return self._mapping_step(scan, params, state, points, motion)
        return self._map_step(scan, params, state, points, motion)

    # --- state ---------------------------------------------------------------------------

    @property
    def race_map(self) -> RaceMap | None:
        """The map once built (or loaded), for saving."""
        return self._plan.race_map if self._plan is not None else None

    @property
    def raceline(self) -> Raceline | None:
        return self._plan.line if self._plan is not None else None

    def place(self, lidar_pose: FloatArray) -> None:
        """Seed the localisation with a known LiDAR pose in the map frame (a start from a
        marked spot); it is still confirmed by matching before the car races."""
        self._pose = np.asarray(lidar_pose, dtype=np.float64).copy()

    def car_pose(self) -> FloatArray:
        """The car's centre of mass in the map frame."""
        return se2.compose(self._pose, se2.inverse(self._mount))

    # --- phases --------------------------------------------------------------------------

    def _motion(self, stamp: float, state: VehicleEstimate) -> FloatArray:
        """The LiDAR's motion since the last scan by wheel speed and commanded steering."""
        dt = 0.0 if self._stamp is None else max(0.0, min(0.2, stamp - self._stamp))
        self._stamp = stamp
        speed = state.measured_speed if state.measured_speed is not None else state.speed
        car = se2.odometry_step(speed, state.steering, self._car.wheelbase, dt)
        return se2.compose(se2.compose(se2.inverse(self._mount), car), self._mount)

    def _keep_out(self, rp: RaceParams) -> float:
        return self._car.width / 2.0 + rp.race_safety_margin

    def _mapping_step(
        self,
        scan: Scan,
        params: LiveParams,
        state: VehicleEstimate,
        points: FloatArray,
        motion: FloatArray,
    ) -> DriveRequest:
        mapper = self._mapper
        assert mapper is not None
        mapper.step(points, motion, scan.stamp)
        rp = params.race
        if self.phase is Phase.MAPPING and mapper.closed:
            snap = mapper.snapshot()
            keep, mu, lim = self._keep_out(rp), params.general.dynamic_friction, self._limits
            self._jobs.submit(scan.stamp, lambda: plan_from_snapshot(snap, keep, mu, lim))
            self.phase = Phase.PLANNING
        if self.phase is Phase.PLANNING:
            plan = self._jobs.poll(scan.stamp)
            if plan is not None:
                assert plan.correction is not None
                self._adopt(plan)
                self._pose = se2.compose(plan.correction, mapper.pose)
                self._mapper = None
                self.phase = Phase.LOST
        request = self._fallback(scan, params, state, rp.mapping_speed)
        debug = {"phase": self.phase.value, "nodes": len(mapper.nodes)}
        return self._with_debug(request, debug)

    def _start_from_map(self, race_map: RaceMap, stamp: float, params: LiveParams) -> None:
        """A map loaded from a file: the car is taken to start where its mapping began."""
        plan = plan_from_map(
            race_map, self._keep_out(params.race), params.general.dynamic_friction, self._limits
        )
        self._adopt(plan)
        self._pose = race_map.start.copy()
        self._mapper = None
        self.phase = Phase.LOST

    def _adopt(self, plan: Plan) -> None:
        self._plan = plan
        self._tracker = Tracker(plan.line, self._car.wheelbase)

    def _replan_if_changed(self, stamp: float, params: LiveParams) -> None:
        plan = self._plan
        assert plan is not None
        done = self._replans.poll(stamp)
        if done is not None:
            line, keep, mu = done
            self._plan = plan = dataclasses.replace(plan, line=line, keep_out=keep, mu=mu)
            self._tracker = Tracker(line, self._car.wheelbase)
        keep, mu = self._keep_out(params.race), params.general.dynamic_friction
        if not self._replans.busy and (
            abs(keep - plan.keep_out) > 1e-6 or abs(mu - plan.mu) > 1e-6
        ):
            rm, lim = plan.race_map, self._limits
            self._replans.submit(stamp, lambda: (plan_line(rm, keep, mu, lim), keep, mu))

    def _map_step(
        self,
        scan: Scan,
        params: LiveParams,
        state: VehicleEstimate,
        points: FloatArray,
        motion: FloatArray,
    ) -> DriveRequest:
        plan, tracker = self._plan, self._tracker
        assert plan is not None and tracker is not None
        self._replan_if_changed(scan.stamp, params)
        rp = params.race
        conf = Confidence(min_inliers=rp.min_inliers)
        predicted = se2.compose(self._pose, motion)
        fix = track(plan.field, points, predicted, conf)
        self._last_fix = fix
        if fix.trusted:
            self._pose = fix.pose
            self._good += 1
            self._bad = 0
        else:
            self._pose = predicted
            self._good = 0
            self._bad += 1
        if self.phase is Phase.RACING and self._bad >= LOST_AFTER:
            self.phase = Phase.LOST
            self._lost_scans = 0
        if self.phase is Phase.LOST:
            self._relocalise(plan, points)
            if self._good >= CONFIRM and self._near_line(tracker):
                self.phase = Phase.RACING
                tracker.reset()
        debug: dict[str, Any] = {
            "phase": self.phase.value,
            "inliers": round(fix.match.inliers, 3),
            "residual": round(fix.match.rms, 4) if math.isfinite(fix.match.rms) else -1.0,
        }
        car = self.car_pose()
        debug["pose"] = [round(float(v), 4) for v in car]
        if self.phase is not Phase.RACING:
            request = self._fallback(scan, params, state, rp.fallback_speed)
            return self._with_debug(request, debug)
        if params.wall_following.use_obstacle_avoidance and self._blocked(
            plan, tracker, points, scan.stamp, state.speed
        ):
            debug["passing"] = True
            return self._with_debug(self._wf5.step(scan, params, state), debug)
        gains = PursuitGains(
            lookahead_base=rp.lookahead_base,
            lookahead_gain=rp.lookahead_gain,
            lookahead_max=rp.lookahead_max,
            delay=rp.actuation_delay,
            understeer=rp.understeer,
            speed_scale=rp.race_speed_scale,
        )
        mu = params.general.dynamic_friction
        cmd = tracker.command(car, max(0.0, state.speed), state.steering, mu, gains)
        line = plan.line
        preview = round(max(state.speed, 0.0) * SPEED_PREVIEW / line.ds)
        # Braking is previewed (the speed loop lags); accelerating is not (a request ahead
        # of the car would take grip the corner's exit still needs).
        ahead = float(line.v[(cmd.index + preview) % len(line.v)])
        speed = min(float(line.v[cmd.index]), ahead) * rp.race_speed_scale
        speed = self._within_grip(speed, state, float(line.kappa[cmd.index]), mu)
        if abs(cmd.lateral_error) > 0.3:  # off the line (after a fallback): ease back onto it
            speed *= max(0.6, 1.0 - 0.5 * (abs(cmd.lateral_error) - 0.3))
        debug.update(
            lateral_error=round(cmd.lateral_error, 4),
            raceline_index=cmd.index,
            lookahead=round(cmd.lookahead, 3),
        )
        return DriveRequest(
            speed, cmd.steering, scan.stamp, speed, SpeedLimit.RACELINE, {"race": debug}
        )

    def _within_grip(self, speed: float, state: VehicleEstimate, kappa: float, mu: float) -> float:
        """The request the VESC's speed loop turns into no more acceleration or braking than
        the friction circle leaves beside the corner's lateral load: it demands about
        ``SPEED_LOOP_GAIN`` × (request − wheel speed)."""
        v = state.measured_speed if state.measured_speed is not None else state.speed
        grip = mu * G
        lateral = v * v * abs(kappa)
        room = math.sqrt(max(0.0, grip * grip - lateral * lateral)) * GRIP_SHARE
        step = room / SPEED_LOOP_GAIN
        return max(v - step, min(v + step, speed))

    def _relocalise(self, plan: Plan, points: FloatArray) -> None:
        self._lost_scans += 1
        if self._good > 0 or self._lost_scans % RELOCALISE_EVERY != 1:
            return
        m = plan.reloc.search(points, self._pose, Window())
        if m is not None and m.inliers >= 0.8:
            self._pose = m.pose

    def _near_line(self, tracker: Tracker) -> bool:
        car = self.car_pose()
        _, lateral, heading = tracker.locate(float(car[0]), float(car[1]))
        return abs(lateral) <= REJOIN_LATERAL and abs(se2.wrap(float(car[2]) - heading)) <= (
            REJOIN_HEADING
        )

    def _blocked(
        self, plan: Plan, tracker: Tracker, points: FloatArray, stamp: float, speed: float
    ) -> bool:
        """Whether a return that is not in the map stands on the line ahead."""
        world = se2.transform(self._pose, points)
        c = plan.field.correspond(world, 0.15)
        unmapped = world[~c.valid]
        if len(unmapped) >= 3:
            line = plan.line
            k = tracker.nearest(float(self._pose[0]), float(self._pose[1]))
            horizon = max(3.0, 1.2 * max(speed, 0.0))
            idx = (k + np.arange(0, int(horizon / line.ds), 2)) % len(line.path)
            ahead = line.path[idx]
            d = np.linalg.norm(unmapped[:, None, :] - ahead[None, :, :], axis=2).min(axis=1)
            if int((d < self._car.width / 2.0 + 0.15).sum()) >= 3:
                self._pass_until = stamp + PASS_HOLD
        return stamp < self._pass_until

    def _fallback(
        self, scan: Scan, params: LiveParams, state: VehicleEstimate, cap: float
    ) -> DriveRequest:
        req = self._wf5.step(scan, params, state)
        if req.speed > cap:
            return dataclasses.replace(
                req, speed=cap, speed_limit=cap, limited_by=SpeedLimit.RACE_CAP
            )
        return req

    @staticmethod
    def _with_debug(request: DriveRequest, race: dict[str, Any]) -> DriveRequest:
        return dataclasses.replace(request, debug={**request.debug, "race": race})
