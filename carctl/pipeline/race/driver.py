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

from carctl.config import CarConfig, LidarConfig, SafetyConfig, SimConfig
from carctl.messages import DriveRequest, FloatArray, Scan, SpeedLimit
from carctl.params import LiveParams
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.physics import G
from carctl.pipeline.race import se2
from carctl.pipeline.race.background import Background
from carctl.pipeline.race.clearance import (
    apex_clearance,
    request_caps,
    speed_for_path,
    turn_in,
)
from carctl.pipeline.race.gridmap import WallField
from carctl.pipeline.race.handling import GripTable, Handling, Stability
from carctl.pipeline.race.localise import Confidence, Fix, Relocaliser, Window, track
from carctl.pipeline.race.mapper import Mapper, MapSnapshot
from carctl.pipeline.race.pursuit import PursuitGains, Tracker, planned_requests
from carctl.pipeline.race.raceline import Raceline, min_curvature_line, plan_speeds
from carctl.pipeline.race.racemap import RaceMap, build_map
from carctl.pipeline.race.scanmatch import Match, scan_points
from carctl.pipeline.speed_profile import CarLimits, grip_profile
from carctl.pipeline.sweep import Sweep, stopping_distance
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

WATCH_EVERY = 4
WATCH_HALF = 2.5
WATCH_STEP = 0.05
WATCH_JUMP = 0.5
WATCH_MARGIN = 0.03
WATCH_KIDNAP = 1.0
"""While racing, a search along the car's heading (±2.5 m every 5 cm) runs every 4 scans
(0.1 s) in the background; a pose more than 0.5 m away where 3 % more of the scan lies on
the map's walls means the car is not where it thinks. Up to 1 m away that is the
tracking's lag along a long straight whose length the map has a little wrong (the scan
pins the position along it only by its far end): the pose is corrected and racing goes
on. Farther, the car was moved (a kidnap): it falls back."""

RELOCALISE_DELAY = 0.1
"""s after which the fast simulator takes a correlative search's result (lockstep)."""

REJOIN_LATERAL = 0.8
REJOIN_HEADING = 0.5
"""m and rad off the line within which racing resumes."""

SPEED_LOOP_GAIN = 12.0
"""1/s: how hard the VESC's speed loop pulls toward the request (the simulator's default)."""

ESTOP_GUARD = 0.1
"""m kept beyond the emergency stop's margin, for a tick that judges a new scan by the
previous request."""

PLAN_STABILITY = Stability(straight=4.0, turning=-4.0)
"""The planned braking keeps the car's yaw this stable (braking into a bend moves load off
the rear; past a critical speed the car oversteers and spins)."""

RAMP_SHARE = 0.9
"""Share of the control step's speed ramp (μ g per second) the plan's speed changes use."""

PLAN_BRAKE_SHARE = 0.85
"""Share of the circles the planned braking uses: braking into a bend at the limit leaves
nothing for a car a little late on its plan to catch up with."""

LIMIT_SHARE = 0.99
LIMIT_STABILITY = Stability(straight=5.0, turning=-2.0)
"""What a request off the plan may ask of the tyres at most: share of each circle and yaw
growth (1/s). The share stays above the plan's ``race_grip`` (0.95), so a car a little
behind its plan out of a bend can catch up: at 0.97 the seed track lapped 16.21 s
against a plan of 16.18 s, at 0.99 16.14 s (with a speed lead of 0.15 s)."""

PLAN_GUARD = 0.15
"""m the planned line keeps beyond the runtime guard's clearance (localisation, a pose
off the line, the scan's noise)."""

APEX_ROUNDS = 2
"""Rounds of the raceline re-solved with the apexes' clearance for the stop's corridor."""

CLEARANCE_ROUNDS = 4
"""Rounds of capping the profile where the emergency stop would fire (each cap changes the
braking before it)."""

REMAP_SCALE = 0.02
REMAP_PRIOR = 50.0
"""A mapping lap whose odometry turned out to read more than 2 % off maps again, its
odometry scaled from the start by that lap's estimate (worth 50 m of measurement): the
first lap's straights were mapped on the wrong scale before its bends had measured it,
and its map is decimetres off (5 % long: 17 cm RMS, and the race hit a wall)."""

PASS_HOLD = 1.0
"""s WF5 keeps passing after the last unmapped return on the line ahead."""


class Phase(Enum):
    MAPPING = "mapping"
    PLANNING = "planning"
    RACING = "racing"
    LOST = "lost"


@dataclass(frozen=True)
class Goal:
    """What a raceline is planned for: clearance to the walls, friction, grip share."""

    keep_out: float  # m from the car's centre line to a wall
    mu: float
    grip: float  # share of each axle's friction circle the profile uses


@dataclass(frozen=True)
class Line:
    """A raceline with the tyre model and grip table it was planned with."""

    line: Raceline
    goal: Goal
    handling: Handling
    limit: GripTable  # the whole friction circle (with load transfer): what may be asked


@dataclass(frozen=True)
class Plan:
    """A map ready to drive on: its localisation field, search and raceline."""

    race_map: RaceMap
    field: WallField
    reloc: Relocaliser
    line: Line
    correction: FloatArray | None  # tracked frame → map frame, for a freshly built map


@dataclass(frozen=True)
class Planner:
    """The car's figures a raceline is planned with (pure data: safe on a worker thread)."""

    car: CarConfig
    sim: SimConfig
    limits: CarLimits
    sweep: Sweep
    clearance: float  # m beyond the stopping distance the line keeps to the walls ahead

    def line(self, race_map: RaceMap, goal: Goal) -> Line:
        """The minimum-curvature line, its speeds within ``goal.grip`` of the tyres, then
        capped where the emergency stop would find the way ahead blocked."""
        handling = Handling.of(self.car, self.sim, goal.mu)
        table = handling.grip_table(goal.grip, PLAN_STABILITY, min(goal.grip, PLAN_BRAKE_SHARE))
        corridor = race_map.corridor
        first = min_curvature_line(corridor, goal.keep_out)
        # The control step ramps the commanded speed at no more than μ g: nor may the plan.
        limits = dataclasses.replace(self.limits, ramp=RAMP_SHARE * goal.mu * G)
        line = plan_speeds(first, goal.mu, limits, table)
        extra = apex_clearance(corridor, line, handling, self.sweep, goal.keep_out)
        path = min_curvature_line(corridor, goal.keep_out, APEX_ROUNDS, extra, first)
        line = plan_speeds(path, goal.mu, limits, table)
        walls = race_map.wall_points()
        gains = PursuitGains(loop_gain=SPEED_LOOP_GAIN)
        cap = np.full(len(line.v), math.inf)
        for _ in range(CLEARANCE_ROUNDS):
            requests = planned_requests(line, 1.0, gains)
            limit = request_caps(line, requests, walls, handling, self.sweep, self.clearance)
            over = np.isfinite(limit) & (requests > limit)
            if not over.any():
                break
            cap = np.where(over, np.minimum(cap, line.v - (requests - limit)), cap)
            v = grip_profile(line.kappa, line.ds, limits, table, cap)
            line = dataclasses.replace(line, v=v)
        return Line(line, goal, handling, handling.grip_table(LIMIT_SHARE, LIMIT_STABILITY))

    def from_map(self, race_map: RaceMap, goal: Goal) -> Plan:
        field = race_map.field()
        return Plan(race_map, field, Relocaliser(field), self.line(race_map, goal), None)

    def from_snapshot(self, snap: MapSnapshot, goal: Goal) -> Plan:
        built = build_map(snap)
        plan = self.from_map(built.race_map, goal)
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
        safety: SafetyConfig | None = None,
    ) -> None:
        self._car = car
        self._safety = safety or SafetyConfig()
        mount = LidarConfig().mount_x if mount_x is None else mount_x
        self._mount = se2.pose(mount, 0.0, 0.0)
        self._sweep = Sweep(
            car, mount, self._safety.estop_side_margin, self._safety.estop_min_beams
        )
        sim = sim or SimConfig()
        clearance = self._safety.estop_margin + ESTOP_GUARD + PLAN_GUARD
        self._planner = Planner(car, sim, CarLimits.of(car, sim), self._sweep, clearance)
        self._wf5 = Wf5Driver(car)
        self._jobs: Background[Plan] = Background()
        self._replans: Background[Line] = Background(lockstep_delay=1.0)
        self._searches: Background[tuple[Match | None]] = Background(
            lockstep_delay=RELOCALISE_DELAY
        )
        self._since_search = se2.pose(0.0, 0.0, 0.0)
        self._watches: Background[tuple[Match | None]] = Background(lockstep_delay=RELOCALISE_DELAY)
        self._since_watch = se2.pose(0.0, 0.0, 0.0)
        self._watch_scans = 0
        self.corrections = 0  # poses the watch corrected in place while racing
        self.odometry_scale = 1.0  # the mapping lap's estimate, carried into the race
        self.remaps = 0  # mapping laps begun again for an odometry scale found far off
        self._mapper: Mapper | None = None if race_map is not None else Mapper()
        self._plan: Plan | None = None
        self._tracker: Tracker | None = None
        self._pose = se2.pose(0.0, 0.0, 0.0)  # LiDAR pose in the map frame
        self._stamp: float | None = None
        self._good = 0
        self._bad = 0
        self._lost_scans = 0
        self._confirming = False  # LOST right after the mapping lap's map: not a fallback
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
        for jobs in (self._jobs, self._replans, self._searches, self._watches):
            jobs.lockstep = value

    @property
    def waited(self) -> float:
        """s of wall time scan steps spent waiting for background results (lockstep only:
        the fast simulator's clock stands still meanwhile)."""
        jobs = (self._jobs, self._replans, self._searches, self._watches)
        return sum(j.waited for j in jobs)

    def reset(self) -> None:
        self._wf5.reset()
        if self._tracker is not None:
            self._tracker.reset()

    def step(self, scan: Scan, params: LiveParams, state: VehicleEstimate) -> DriveRequest:
        motion = self._motion(scan.stamp, state)
        if self._mapper is None:
            motion = motion * self.odometry_scale  # the mapper scales its own
        points = scan_points(scan, SCAN_STRIDE, SCAN_RANGE)
        if self._preloaded is not None:
            self._start_from_map(self._preloaded, scan.stamp, params)
            self._preloaded = None
        if self.phase is Phase.PLANNING and self._mapper is None:
            return self._loading_step(scan, params, state, motion)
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
        return self._plan.line.line if self._plan is not None else None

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

    def _goal(self, params: LiveParams) -> Goal:
        rp = params.race
        keep_out = self._car.width / 2.0 + rp.race_safety_margin
        return Goal(keep_out, params.general.dynamic_friction, rp.race_grip)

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
        if self.phase is Phase.MAPPING and mapper.closed and self._remap(mapper):
            mapper = self._mapper
            assert mapper is not None
        if self.phase is Phase.MAPPING and mapper.closed:
            snap, goal, planner = mapper.snapshot(), self._goal(params), self._planner
            self._jobs.submit(scan.stamp, lambda: planner.from_snapshot(snap, goal))
            self.phase = Phase.PLANNING
        if self.phase is Phase.PLANNING:
            plan = self._jobs.poll(scan.stamp)
            if plan is not None:
                assert plan.correction is not None
                self._adopt(plan)
                self._pose = se2.compose(plan.correction, mapper.pose)
                self.odometry_scale = mapper.scale
                self._mapper = None
                self.phase = Phase.LOST
                self._confirming = True
        # Once the loop is closed the map's scans are taken: WF5 need not crawl for them.
        cap = rp.mapping_speed if self.phase is Phase.MAPPING else rp.planning_speed
        request = self._fallback(scan, params, state, cap)
        debug = {"phase": self.phase.value, "nodes": len(mapper.nodes)}
        return self._with_debug(request, debug)

    def _remap(self, mapper: Mapper) -> bool:
        """Start mapping again, from here, when the odometry's scale was found far off."""
        if self.remaps > 0 or abs(mapper.scale - 1.0) <= REMAP_SCALE:
            return False
        cfg = dataclasses.replace(mapper.config, scale_start=mapper.scale, scale_prior=REMAP_PRIOR)
        self._mapper = Mapper(cfg)
        self.remaps += 1
        return True

    def _start_from_map(self, race_map: RaceMap, stamp: float, params: LiveParams) -> None:
        """A map loaded from a file: the car is taken to start where its mapping began;
        its raceline is planned in the background (seconds) while WF5 drives."""
        goal, planner = self._goal(params), self._planner
        self._jobs.submit(stamp, lambda: planner.from_map(race_map, goal))
        self._pose = race_map.start.copy()
        self._mapper = None
        self.phase = Phase.PLANNING

    def _loading_step(
        self, scan: Scan, params: LiveParams, state: VehicleEstimate, motion: FloatArray
    ) -> DriveRequest:
        """Waiting for a loaded map's plan: WF5 drives, odometry carries the pose."""
        self._pose = se2.compose(self._pose, motion)
        plan = self._jobs.poll(scan.stamp)
        if plan is not None:
            self._adopt(plan)
            self.phase = Phase.LOST
        request = self._fallback(scan, params, state, params.race.mapping_speed)
        return self._with_debug(request, {"phase": self.phase.value})

    def _adopt(self, plan: Plan) -> None:
        self._plan = plan
        self._tracker = Tracker(plan.line.line, self._car.wheelbase)

    def _replan_if_changed(self, stamp: float, params: LiveParams) -> None:
        plan = self._plan
        assert plan is not None
        done = self._replans.poll(stamp)
        if done is not None:
            self._plan = plan = dataclasses.replace(plan, line=done)
            self._tracker = Tracker(done.line, self._car.wheelbase)
        goal = self._goal(params)
        if not self._replans.busy and goal != plan.line.goal:
            rm, planner = plan.race_map, self._planner
            self._replans.submit(stamp, lambda: planner.line(rm, goal))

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
        fix = self._localise(plan, tracker, params, points, motion, scan.stamp)
        debug: dict[str, Any] = {
            "phase": self.phase.value,
            "inliers": round(fix.match.inliers, 3),
            "residual": round(fix.match.rms, 4) if math.isfinite(fix.match.rms) else -1.0,
        }
        debug["pose"] = [round(float(v), 4) for v in self.car_pose()]
        if self.phase is not Phase.RACING:
            # The pose the mapping lap handed over is confirmed before the car races; WF5
            # drives on as it did while planning. A fallback from racing is capped lower.
            rp = params.race
            cap = rp.planning_speed if self._confirming else rp.fallback_speed
            request = self._fallback(scan, params, state, cap)
            return self._with_debug(request, debug)
        if params.wall_following.use_obstacle_avoidance and self._blocked(
            plan, tracker, points, scan.stamp, state.speed
        ):
            debug["passing"] = True
            return self._with_debug(self._wf5.step(scan, params, state), debug)
        return self._race_request(scan, params, state, plan.line, tracker, debug)

    def _localise(
        self,
        plan: Plan,
        tracker: Tracker,
        params: LiveParams,
        points: FloatArray,
        motion: FloatArray,
        stamp: float,
    ) -> Fix:
        """The pose in the map from this scan, and the phase it leaves the driver in:
        RACING loses the line after ``LOST_AFTER`` untrusted scans or a kidnap; LOST
        relocalises until the pose has been trusted ``CONFIRM`` times near the line."""
        conf = Confidence(min_inliers=params.race.min_inliers)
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
        if self.phase is Phase.RACING and self._watch(plan, points, motion, stamp, fix):
            self._good, self._bad = 0, LOST_AFTER  # a better pose elsewhere: not this one
        if self.phase is Phase.RACING and self._bad >= LOST_AFTER:
            self.phase = Phase.LOST
            self._lost_scans = 0
        if self.phase is Phase.LOST:
            self._relocalise(plan, points, motion, stamp)
            if self._good >= CONFIRM and self._near_line(tracker):
                self.phase = Phase.RACING
                self._confirming = False
                tracker.reset()
        return fix

    def _race_request(
        self,
        scan: Scan,
        params: LiveParams,
        state: VehicleEstimate,
        pl: Line,
        tracker: Tracker,
        debug: dict[str, Any],
    ) -> DriveRequest:
        """Pure pursuit on the raceline, slowed where the e-stop would find the way
        blocked and where the car is off the line."""
        rp = params.race
        gains = PursuitGains(
            lookahead_base=rp.lookahead_base,
            lookahead_gain=rp.lookahead_gain,
            lookahead_max=rp.lookahead_max,
            delay=rp.actuation_delay,
            speed_scale=rp.race_speed_scale,
            loop_gain=SPEED_LOOP_GAIN,
        )
        wheel = state.measured_speed if state.measured_speed is not None else state.speed
        wheel *= self.odometry_scale  # the wheel speed as the mapping lap's scans measured it
        car = self.car_pose()
        cmd = tracker.command(car, max(0.0, wheel), pl.handling, pl.limit, gains, scan.stamp)
        kappa = float(tracker.line.kappa[cmd.index])
        mu = params.general.dynamic_friction
        speed, steering = self._clear(scan, cmd.speed, cmd.steering, kappa, mu)
        if speed < cmd.speed - 1e-6:
            debug["clearance_cap"] = round(speed, 3)
        speed = tracker.within_grip(speed, cmd.acting_speed, pl.limit, SPEED_LOOP_GAIN)
        if abs(cmd.lateral_error) > 0.3:  # off the line (after a fallback): ease back onto it
            speed *= max(0.6, 1.0 - 0.5 * (abs(cmd.lateral_error) - 0.3))
        tracker.sent(speed, cmd.acting_speed, pl.handling, SPEED_LOOP_GAIN)
        debug.update(
            lateral_error=round(cmd.lateral_error, 4),
            raceline_index=cmd.index,
            lookahead=round(cmd.lookahead, 3),
            body_slip=round(cmd.body_slip, 4),
            planned_speed=round(cmd.planned_speed, 3),
            arc=round(cmd.arc, 4),
            a_long=round(cmd.a_long, 3),
        )
        return DriveRequest(
            speed, steering, scan.stamp, speed, SpeedLimit.RACELINE, {"race": debug}
        )

    def _clear(
        self, scan: Scan, speed: float, steering: float, kappa: float, mu: float
    ) -> tuple[float, float]:
        """The request, or a slower one where the emergency stop would find every arc
        blocked inside the stopping distance of ``speed`` (its reach is taken from the
        request), turning in where that clears the way (:func:`clearance.turn_in`): the
        raceline brakes late toward walls a straight stop could not clear."""
        cfg = self._safety
        if not cfg.emergency_stop or speed < cfg.estop_min_speed:
            return speed, steering
        margin = cfg.estop_margin + ESTOP_GUARD
        reach = stopping_distance(speed, mu, margin)
        best, free = steering, -math.inf
        x, y = self._sweep.returns(scan, reach)  # once for both arcs tried
        for angle in dict.fromkeys((steering, turn_in(steering, kappa))):
            path = self._sweep.free_path_points(x, y, speed, mu, angle)
            if path >= reach:
                return speed, angle
            if path > free:
                best, free = angle, path
        return min(speed, speed_for_path(free, mu, margin)), best

    def _relocalise(self, plan: Plan, points: FloatArray, motion: FloatArray, stamp: float) -> None:
        """The correlative search (tens of milliseconds and more) runs off the scan path;
        its pose, carried on by the odometry since its scan, is taken when it is done."""
        self._since_search = se2.compose(self._since_search, motion)
        done = self._searches.poll(stamp)
        if done is not None:
            found = done[0]
            if found is not None and found.inliers >= 0.8 and self._good == 0:
                self._pose = se2.compose(found.pose, self._since_search)
        if self._good == 0 and not self._searches.busy:
            reloc, pts, centre = plan.reloc, points.copy(), self._pose.copy()
            self._searches.submit(stamp, lambda: (reloc.search(pts, centre, Window()),))
            self._since_search = se2.pose(0.0, 0.0, 0.0)

    def _watch(
        self, plan: Plan, points: FloatArray, motion: FloatArray, stamp: float, fix: Fix
    ) -> bool:
        """Whether a correlative search around the pose (off the scan path, every few
        scans) found the scan fitting the map clearly better far from here (the car was
        moved); a better fit nearer corrects the pose in place."""
        self._since_watch = se2.compose(self._since_watch, motion)
        moved = False
        done = self._watches.poll(stamp)
        if done is not None and done[0] is not None:
            found = done[0]
            pose = se2.compose(found.pose, self._since_watch)
            jump = float(np.hypot(*(pose[:2] - self._pose[:2])))
            if jump > WATCH_JUMP and found.inliers >= fix.match.inliers + WATCH_MARGIN:
                self._pose = pose
                moved = jump > WATCH_KIDNAP
                self.corrections += 0 if moved else 1
        self._watch_scans += 1
        if not self._watches.busy and self._watch_scans >= WATCH_EVERY:
            self._watch_scans = 0
            reloc, pts, centre = plan.reloc, points.copy(), self._pose.copy()
            self._watches.submit(
                stamp, lambda: (reloc.search_along(pts, centre, WATCH_HALF, WATCH_STEP),)
            )
            self._since_watch = se2.pose(0.0, 0.0, 0.0)
        return moved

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
            line = plan.line.line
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
