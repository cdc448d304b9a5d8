"""Wall following 5 (docs/algorithms.md#wall-following-5-wf5): the main driver.

Stateless per scan apart from the steering PID and a pass's side: points, walls, circles,
curve ahead, predicted point, target, steering, and the physical speed law (corner speed,
braking point, free distance). Each speed term has a name; the one that binds is reported
so the HUD can show why the car goes as fast as it does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from carctl.config import CarConfig
from carctl.messages import (
    DriveRequest,
    FloatArray,
    Scan,
    SpeedAdjust,
    SpeedLimit,
    request_label,
)
from carctl.params import LiveParams, WallFollowingParams
from carctl.pipeline import physics
from carctl.pipeline.avoidance import (
    RETURN_SPACING,
    Pass,
    PassConfig,
    plan_pass,
    thin_returns,
)
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.circle import INVALID_CIRCLE, Circle, fit_circle
from carctl.pipeline.curve import CentrePreview, CurveInfo, analyse_curve, trace_centre
from carctl.pipeline.guidance import FREE, Guidance, LineAhead
from carctl.pipeline.pid import Pid
from carctl.pipeline.points import Points, scan_to_points
from carctl.pipeline.recognition import Recognition, recognise, solid_voxels
from carctl.pipeline.recovery import Recovery
from carctl.pipeline.sweep import without_lone_returns
from carctl.pipeline.target import centre_target, farthest_target, tangent_target, walls_at
from carctl.pipeline.timing import NULL_PROBE, Probe
from carctl.pipeline.voxels import in_voxels
from carctl.pipeline.walls import Walls, split_walls

TURN_GRIP = 0.75
"""Share of μ the steering limit lets a turn use: the rest keeps room to brake in the turn."""

BRAKE_SHARE = 0.6
"""Share of μ g the braking point plans with: braking into a bend must leave grip for
turning in, and the bend's radius is only known roughly until the car is in it."""

BRAKE_GRIP = 0.85
"""Share of μ the friction circle is drawn with for braking in a turn: braking moves load
off the rear axle, which then slides first and spins the car."""

ACCEL_FLOOR = 0.1
BRAKE_FLOOR = 0.3
"""Shares of μ g always left for speeding up and for braking in a turn, whatever the
friction circle says: a car at its cornering limit must still be able to slow down for a
tightening bend rather than run wide; speeding up there can wait."""

LOADED_SHARE = 0.5
"""A turn loading the tyres sideways with more than this share of μ g limits speed changes
to what the friction circle leaves; below it the acceleration controller alone suffices."""

SCAN_PERIOD = 1.0 / 40.0
"""Time one speed request stands before the next scan replaces it (UST-10LX: 40 Hz)."""

DEBUG_POINTS = 60
"""Wall points per wall sent to the HUD: enough to draw the wall, cheap to serialise."""

EMERGENCY_RATIO = 0.8
"""Target closer than this share of the predicted distance: an unexpected sharp curve."""

SPECK_RANGE = 4.0
"""m within which a voxel holding a single return is a speck, not a surface."""

OBSTACLE_HORIZON = 3.0
OBSTACLE_LOOKAHEAD_S = 1.2
"""An obstacle counts once it is within max(3 m, 1.2 s of travel): room to move across."""

PASS_MEMORY_S = 0.5
"""s a pass keeps its side after the last scan that planned one: a scan or two whose
driver's line looks clear (its target swung aside in a bend, the box's voxels thinned
by the beams) does not end it."""

FREE_DISTANCE_MARGIN = 0.2
"""Metres kept to a wall straight ahead on top of the braking margin."""


MIN_PATH_RADIUS = 0.3

UPPER_OFFSET = 2.0
"""The upper circle spans the bend and the straights around it, so it is wider than the
bend; its path radius is taken a whole track width inside it."""

WALL_MIN_POINTS = 8
"""Fewer returns than this are a post or a corner, not a wall to follow."""

MIN_WALL_RADIUS = 0.25
"""Smaller circles come from a clump of points, not from a wall the car could follow."""


MIN_TARGET_AHEAD = 0.2
"""A target less far ahead than this share of the look-ahead means the circles no longer
describe the track (a hairpin seen from inside): aim at the deepest free direction."""


TARGET_DEVIATION_SHARE = 0.25
"""Circle target farther than this share of the local track width from the centre of the
wall points themselves: the circles no longer describe the walls (an S-bend, a kink)."""


def points_centre(walls: Walls, px: float, py: float) -> tuple[float, float] | None:
    """Midpoint of the left and right wall points nearest to (px, py), with the track
    width there; None when a wall has no points."""
    if walls.left_x.shape[0] == 0 or walls.right_x.shape[0] == 0:
        return None
    kl = int(((walls.left_x - px) ** 2 + (walls.left_y - py) ** 2).argmin())
    kr = int(((walls.right_x - px) ** 2 + (walls.right_y - py) ** 2).argmin())
    lx, ly = float(walls.left_x[kl]), float(walls.left_y[kl])
    rx, ry = float(walls.right_x[kr]), float(walls.right_y[kr])
    return (lx + rx) / 2.0, (ly + ry) / 2.0


def checked_target(
    walls: Walls, target: tuple[float, float], distance: float
) -> tuple[float, float]:
    """The circle target, or the wall points' own centre when the circles stray from it."""
    centre = points_centre(walls, distance, 0.0)
    if centre is None:
        return target
    kl = int(((walls.left_x - centre[0]) ** 2 + (walls.left_y - centre[1]) ** 2).argmin())
    kr = int(((walls.right_x - centre[0]) ** 2 + (walls.right_y - centre[1]) ** 2).argmin())
    width = math.hypot(
        float(walls.left_x[kl] - walls.right_x[kr]), float(walls.left_y[kl] - walls.right_y[kr])
    )
    deviation = math.hypot(target[0] - centre[0], target[1] - centre[1])
    return centre if deviation > TARGET_DEVIATION_SHARE * width else target


def deepest_direction(points: Points, distance: float) -> tuple[float, float]:
    """A point at ``distance`` toward the farthest return in front of the car."""
    ahead = np.abs(points.angles) <= math.pi / 2.0
    if not ahead.any():
        return distance, 0.0
    k = int(np.argmax(np.where(ahead, points.ranges, -1.0)))
    a = float(points.angles[k])
    return distance * math.cos(a), distance * math.sin(a)


def wall_circle(x: FloatArray, y: FloatArray) -> Circle:
    """The circle of one wall, or invalid when the points cannot describe a wall."""
    c = fit_circle(x, y, WALL_MIN_POINTS)
    return c if c.r >= MIN_WALL_RADIUS else INVALID_CIRCLE


"""Smallest path radius (m) a corner speed is computed for."""


def predicted_distance(speed: float, max_distance: float) -> float:
    """Look-ahead d = min(0.1 + 0.35 v, max_predicted_distance), never zero."""
    return max(0.05, min(0.1 + 0.35 * max(0.0, speed), max_distance))


def path_radius(circle: Circle, half_width: float) -> float:
    """Radius of the track centre along a wall circle: inside it (outer wall) or outside."""
    if not circle.valid:
        return math.inf
    inside = math.hypot(circle.cx, circle.cy) < circle.r
    r = circle.r - half_width if inside else circle.r + half_width
    return max(MIN_PATH_RADIUS, r)


def half_track_width(left: Circle, right: Circle) -> float:
    """Half the track width at the car, from its distances to both wall circles."""
    if left.valid and right.valid:
        return (left.distance(0.0, 0.0) + right.distance(0.0, 0.0)) / 2.0
    wall = left if left.valid else right
    return wall.distance(0.0, 0.0) if wall.valid else 0.0


def free_distance(points: Points, curvature: float, half_width: float) -> float:
    """Path length to the nearest return in the car-wide band along the steered arc.

    In a curve the car does not drive straight, so a wall straight ahead is no threat; a
    wall on the arc it is actually steering is.
    """
    if points.size == 0:
        return math.inf
    x, y = points.x, points.y
    if abs(curvature) < 1e-3:
        return _free_straight(x, y, half_width)
    radius = 1.0 / curvature
    side = 1.0 if radius > 0.0 else -1.0
    off = np.abs(np.hypot(x, y - radius) - abs(radius))
    # The angle along the arc only for the returns in the car-wide band, not for all.
    band = (off < half_width).nonzero()[0]
    phi = np.arctan2(x[band], side * (radius - y[band]))
    ahead = phi[phi > 0.0]
    return float(abs(radius) * ahead.min()) if ahead.shape[0] else math.inf


def _free_straight(x: FloatArray, y: FloatArray, half_width: float) -> float:
    hit = (x > 0.0) & (np.abs(y) < half_width)
    return float(x[hit].min()) if hit.any() else math.inf


def free_distances(points: Points, curvatures: list[float], half_width: float) -> FloatArray:
    """:func:`free_distance` of several arcs, equal to it to the bit, with one pass over
    the returns for all of them: near a box the steering tries 25 arcs on every scan."""
    out = np.full(len(curvatures), math.inf)
    if points.size == 0 or not curvatures:
        return out
    x, y = points.x, points.y
    curvature = np.asarray(curvatures, dtype=np.float64)
    straight = np.abs(curvature) < 1e-3
    if bool(straight.any()):
        out[straight] = _free_straight(x, y, half_width)
    arcs = (~straight).nonzero()[0]
    if arcs.shape[0] == 0:
        return out
    radius = 1.0 / curvature[arcs]
    size = np.abs(radius)
    across = y - radius[:, None]
    # In the band, |hypot(x, across) - |r|| < half width. np.hypot is slow, so the squared
    # distance first keeps a ring a little wider than the band (never narrower, whatever
    # the rounding), and the band test proper runs on that ring alone.
    d2 = x * x + across * across
    slack = 1e-9 * (size + half_width)
    inner = np.maximum(size - half_width - slack, 0.0) ** 2
    outer = (size + half_width + slack) ** 2
    arc, ret = ((d2 >= inner[:, None]) & (d2 <= outer[:, None])).nonzero()
    band = np.abs(np.hypot(x[ret], across[arc, ret]) - size[arc]) < half_width
    arc, ret = arc[band], ret[band]
    side = np.where(radius > 0.0, 1.0, -1.0)
    phi = np.arctan2(x[ret], side[arc] * (radius[arc] - y[ret]))
    ahead = phi > 0.0
    nearest = np.full(arcs.shape[0], np.inf)
    np.minimum.at(nearest, arc[ahead], phi[ahead])
    out[arcs] = size * nearest
    return out


ARC_CHOICES = 25
"""Steering angles tried, across the allowed range, when the steered arc meets a return."""

ARC_CLEARANCE = 0.03
"""m kept between the car's side and a return on the arc it steers near a box."""


def clear_steering(
    points: Points, steering: float, bound: float, wheelbase: float, half: float, need: float
) -> float:
    """``steering`` if its arc is clear of every return for ``need`` m, else the clear
    angle within ``bound`` nearest it, else the angle whose arc runs clear the farthest.

    The planner's lines follow a centre traced through the walls, which fails to start or
    jumps by half a gap where a box joins a wall's points; the arc the car steers is the
    one it sweeps, whatever the lines said. Traced on Spielberg placements 4 and 9: slowed
    to 1.1–1.7 m/s beside a box, the target flipped between the gap and the driver's line
    scan by scan, and the car steered into the box's corner."""
    free = free_distance(points, math.tan(steering) / wheelbase, half)
    if free >= need or bound <= 0.0:
        return steering
    angles = np.linspace(-bound, bound, ARC_CHOICES)
    # A return farther than ``need`` plus the half width from the car is farther than
    # ``need`` along every arc: it can neither make an arc clear nor rank the blocked ones.
    near = points.ranges < need + half + 1e-6
    frees = free_distances(points.where(near), [math.tan(a) / wheelbase for a in angles], half)
    ok = frees >= need
    if bool(ok.any()):
        return float(angles[ok][np.argmin(np.abs(angles[ok] - steering))])
    best = int(np.argmax(frees))
    return float(angles[best]) if float(frees[best]) > free else steering


def speed_floor(p: WallFollowingParams, free: float, a: float) -> tuple[float, SpeedLimit]:
    """``min_speed`` and its name, or with obstacle avoidance on the speed that stops the
    car ``FREE_DISTANCE_MARGIN`` short of the first return ``free`` m along its steered
    path where that is lower: at the floor the car ran into a box it was steering round
    too slowly to clear. Only that close: the braking margin on top would stop the car for
    good before every box it passes near, and a stopped car stays stuck."""
    floor = min(p.min_speed, p.max_speed)
    if p.use_obstacle_avoidance and math.isfinite(free):
        creep = math.sqrt(2.0 * a * max(0.0, free - FREE_DISTANCE_MARGIN))
        if creep < floor:
            return creep, SpeedLimit.FREE_DISTANCE
    return floor, SpeedLimit.MIN_SPEED


def steering_bound(p: WallFollowingParams, car: CarConfig, speed: float, mu: float) -> float:
    """The steering magnitude allowed at ``speed``: the friction limit
    (docs/algorithms.md#physics), floored, hardware-capped."""
    hardware = min(math.radians(p.max_steering_angle), car.max_steering_angle)
    floor = p.min_possible_steering_angle * hardware
    return min(hardware, max(floor, physics.steering_limit(speed, mu, car.wheelbase)))


def _thin(x: FloatArray, y: FloatArray) -> list[list[float]]:
    step = max(1, x.shape[0] // DEBUG_POINTS)
    xs = x[::step]
    pairs = np.empty((xs.shape[0], 2))  # what np.column_stack builds, without its wrapper
    pairs[:, 0] = xs
    pairs[:, 1] = y[::step]
    return pairs.tolist()


def solid_points(rec: Recognition, points: Points) -> Points:
    """The returns in the recognition's solid voxels (for the free-distance term and the
    obstacle planner).

    The returns themselves, not the voxel centres: a return lies up to half a voxel edge
    from its centre (7.5 cm at 0.15 m), so a line clear of every centre by the clearance
    could still take the car's side into a box face (Spielberg, placement 4: a face 0.15 m
    off the driver's line, its centres 0.22 m off, hit at 8.7 m/s). Within
    ``SPECK_RANGE`` a surface returns several beams per voxel (a 0.15 m voxel at 2 m spans
    17 beams of 0.25°); a voxel of one return there is a speck — dust, a grazed edge —
    that DBSCAN joined to the wall next to it, not something to brake for.
    """
    v = rec.voxels
    near = np.hypot(v.x, v.y) < SPECK_RANGE
    keep = solid_voxels(rec) & ~(near & (v.counts < 2))
    inside = in_voxels(v, keep, points.x, points.y)
    return points.where(inside)


def walls_of(rec: Recognition) -> Walls:
    """The recognition's left/right walls in the split's layout."""
    return Walls(rec.left.x, rec.left.y, rec.right.x, rec.right.y)


@dataclass(frozen=True)
class SpeedDecision:
    speed: float
    limited_by: SpeedLimit
    terms: dict[SpeedLimit, float]
    adjusted: SpeedAdjust = SpeedAdjust.NONE


@dataclass(frozen=True)
class Grip:
    """What the speed terms plan with: μ, and the braking (m/s²) the car can count on.
    In a loaded turn that is what the friction circle leaves beside the turn, the same
    limit the grip rule puts on each request: a braking point planned with straight-line
    braking while the car is still in a bend comes too late (a kink after a long bend)."""

    mu: float
    brake: float


@dataclass
class Wf5State:
    """What WF5 keeps from one scan to the next, and nothing else: the steering PID, the
    side of the pass it is making and when it last planned one, and the recovery from a
    block (which remembers the last stop)."""

    pid: Pid
    recovery: Recovery
    pass_side: str = ""  # "left" or "right" while a pass is under way, "" when none
    pass_stamp: float = -math.inf

    @classmethod
    def initial(cls, car: CarConfig) -> Wf5State:
        return cls(Pid(), Recovery(car))

    def reset(self) -> None:
        self.pid.reset()
        self.pass_side, self.pass_stamp = "", -math.inf
        self.recovery.reset()

    def passing(self, stamp: float) -> bool:
        """Whether a pass was planned within ``PASS_MEMORY_S`` of ``stamp``."""
        return stamp - self.pass_stamp <= PASS_MEMORY_S


@dataclass(frozen=True)
class Perception:
    """What one scan shows: the returns, the recognition chain's result when it runs, the
    two walls and the wall model with the curve ahead."""

    points: Points
    rec: Recognition | None
    walls: Walls
    curve: CurveInfo


@dataclass(frozen=True)
class Aim:
    """Where the car heads: the look-ahead, the target (moved past an obstacle when one is
    in the way), the traced centre, the pass if any and the returns that stand ahead."""

    distance: float
    target: tuple[float, float]
    preview: CentrePreview
    passing: Pass | None
    ahead: Points


@dataclass(frozen=True)
class Steer:
    """The steering: the PID's output, the angle after the limit and the arc check, the
    limit itself, the error it came from and the target's distance."""

    raw: float
    angle: float
    bound: float
    error: float
    target_distance: float


class _Planned(NamedTuple):
    """What :meth:`Wf5Driver.plan` saw, for :meth:`Wf5Driver.drive`."""

    scan: Scan
    params: LiveParams
    state: VehicleEstimate
    seen: Perception
    preview: CentrePreview | None


def line_ahead(preview: CentrePreview, max_speed: float, mu: float) -> LineAhead:
    """The traced centre as the line WF5 follows, with the speed its curvature allows."""
    turn = np.maximum(preview.curvature, 1e-6)
    speed = np.minimum(max_speed, np.sqrt(TURN_GRIP * mu * physics.G / turn))
    half = np.full(preview.x.shape[0], preview.half_width)
    left = preview.left if preview.left is not None else half
    right = preview.right if preview.right is not None else half
    return LineAhead(preview.x, preview.y, preview.s, left, right, speed)


def offset_target(
    preview: CentrePreview, tx: float, ty: float, offset: float
) -> tuple[float, float]:
    """The target moved ``offset`` m to the left across the traced centre's direction near
    it (across the line of sight when the trace is too short to have one)."""
    n = preview.x.shape[0]
    if n >= 2:
        k = int(np.argmin((preview.x - tx) ** 2 + (preview.y - ty) ** 2))
        a, b = (k, k + 1) if k + 1 < n else (k - 1, k)
        dx, dy = float(preview.x[b] - preview.x[a]), float(preview.y[b] - preview.y[a])
    else:
        dx, dy = tx, ty
    norm = math.hypot(dx, dy)
    if norm < 1e-9:
        return tx, ty + offset
    return tx - offset * dy / norm, ty + offset * dx / norm


class Wf5Driver:
    """WF5: aim at the track centre, steer by PID, drive as fast as friction allows.

    Each scan goes through named stages — perceive, aim, steer, speed — whose results are
    small frozen records; what persists between scans is in :class:`Wf5State`."""

    name = "wf5"

    def __init__(self, car: CarConfig) -> None:
        self._car = car
        self.state = Wf5State.initial(car)
        self.probe: Probe = NULL_PROBE
        self._planned: _Planned | None = None

    def reset(self) -> None:
        self.state.reset()

    def step(self, scan: Scan, params: LiveParams, state: VehicleEstimate) -> DriveRequest:
        self._trace(scan, params, state)  # plan() without the line no one asks for here
        return self.drive(FREE)

    def plan(self, scan: Scan, params: LiveParams, state: VehicleEstimate) -> LineAhead | None:
        """Perceive the scan and trace the centre ahead: the line :meth:`drive` follows,
        for a behaviour layer to place the car beside it (None without walls)."""
        preview = self._trace(scan, params, state)
        if preview is None:
            return None
        return line_ahead(preview, params.wall_following.max_speed, params.general.dynamic_friction)

    def _trace(
        self, scan: Scan, params: LiveParams, state: VehicleEstimate
    ) -> CentrePreview | None:
        """Perceive the scan and trace the centre ahead, for :meth:`drive`."""
        seen = self._perceive(scan, params)
        preview = None
        if seen.curve.left.valid or seen.curve.right.valid:
            preview = trace_centre(seen.walls)
            self.probe.mark("preview")
        self._planned = _Planned(scan, params, state, seen, preview)
        return preview

    def drive(self, guidance: Guidance) -> DriveRequest:
        """The request for the scan :meth:`plan` perceived, ``guidance.offset`` m left of
        the track centre and at most ``guidance.speed_cap``."""
        planned = self._planned
        if planned is None:
            raise RuntimeError("drive() before plan()")
        self._planned = None
        scan, params, state, seen, preview = planned
        p = params.wall_following
        mu = params.general.dynamic_friction
        if preview is None:
            return self._no_walls(scan, seen)
        speed_now = max(0.0, state.speed)
        aim = self._aim(scan, p, mu, seen, preview, speed_now, guidance.offset)
        steer = self._steer(scan, p, mu, aim, speed_now)
        cap = None
        if math.isfinite(guidance.speed_cap):
            cap = (guidance.reason, guidance.speed_cap)
        decision = self._speed(p, mu, speed_now, seen, aim, steer, cap)
        self.probe.mark("speed")
        debug = self._debug(seen, aim, steer, decision)
        request = DriveRequest(
            decision.speed,
            steer.angle,
            scan.stamp,
            decision.speed,
            decision.limited_by,
            debug,
            decision.adjusted,
        )
        if p.use_obstacle_avoidance and p.obstacle_recovery:
            request = self._recover(scan, state, request, aim)
        self.probe.mark("debug")
        return request

    def _perceive(self, scan: Scan, params: LiveParams) -> Perception:
        """Points, walls (from the recognition chain when it runs), circles and curve."""
        p = params.wall_following
        probe = self.probe
        if p.drop_lone_returns:
            scan = without_lone_returns(scan)
        points = scan_to_points(scan, p.usable_laser_range, p.max_laser_range)
        probe.mark("points")
        rec: Recognition | None = None
        if p.use_voxel or p.use_obstacle_avoidance:  # obstacles come from the chain too
            rec = recognise(points, params, probe)
            walls = walls_of(rec)
            if min(rec.left.n, rec.right.n) < WALL_MIN_POINTS:
                # One side has no wall the chain could cluster (at a hairpin's apex the
                # inner wall turns away behind the car): the raw split still sees both.
                walls = split_walls(points, p.usable_laser_range_wall_detection)
        else:
            walls = split_walls(points, p.usable_laser_range_wall_detection)
            probe.mark("walls")
        left = wall_circle(walls.left_x, walls.left_y)
        right = wall_circle(walls.right_x, walls.right_y)
        probe.mark("circles")
        curve = analyse_curve(walls, left, right, p.radius_curve_entry_proportion)
        probe.mark("curve")
        return Perception(points, rec, walls, curve)

    def _no_walls(self, scan: Scan, seen: Perception) -> DriveRequest:
        """Stand still: neither wall could be modelled."""
        self.state.pid.reset()
        why: dict[str, Any] = {"curve": "none", "points": seen.points.size}
        if seen.rec is not None:
            why["recognition"] = seen.rec  # what the chain saw instead of walls
        return DriveRequest(0.0, 0.0, scan.stamp, 0.0, SpeedLimit.NO_WALLS, why)

    def _aim(
        self,
        scan: Scan,
        p: WallFollowingParams,
        mu: float,
        seen: Perception,
        preview: CentrePreview,
        speed_now: float,
        offset: float = 0.0,
    ) -> Aim:
        """The target at the look-ahead (``offset`` m left of where it would be, across
        the traced centre), and the way past an obstacle."""
        probe = self.probe
        distance = predicted_distance(speed_now, p.max_predicted_distance)
        tx, ty = self._target(p, seen.curve, seen.walls, seen.points, distance)
        if offset != 0.0:
            tx, ty = offset_target(preview, tx, ty, offset)
        probe.mark("target")
        # With the chain running, what stands ahead is the returns in its solid voxels: a
        # spurious return or a dust speck is noise to DBSCAN, not a wall to brake for or to
        # steer round.
        rec = seen.rec
        ahead = seen.points if rec is None else solid_points(rec, seen.points)
        aim = Aim(distance, (tx, ty), preview, None, ahead)
        if p.use_obstacle_avoidance and rec is not None:
            passing = self._plan_pass(scan, p, mu, seen, aim, speed_now)
            if passing is not None:
                aim = replace(aim, target=passing.target, passing=passing)
        probe.mark("avoidance")
        return aim

    def _plan_pass(
        self,
        scan: Scan,
        p: WallFollowingParams,
        mu: float,
        seen: Perception,
        aim: Aim,
        speed_now: float,
    ) -> Pass | None:
        """The obstacle planner on the thinned solid returns; remembers the pass's side."""
        st = self.state
        preview, ahead = aim.preview, aim.ahead
        thin = thin_returns(ahead.x, ahead.y, RETURN_SPACING)
        cfg = PassConfig(
            mu=mu,
            car_width=self._car.width,
            horizon=max(OBSTACLE_HORIZON, OBSTACLE_LOOKAHEAD_S * speed_now),
            grip=TURN_GRIP,
            stop_margin=p.brake_safety_margin,
            # The candidates' span: the circles fitted to the few voxels of a corner's
            # inner wall, seen only up to its apex, put that wall too near and shut out
            # the gap beside a box there; the two nearest wall returns do not.
            half_width=max(half_track_width(seen.curve.left, seen.curve.right), preview.half_width),
            front=0.0,  # the LiDAR's x: the bumper is a few cm further, never behind
            keep=st.pass_side if st.passing(scan.stamp) else "",
        )
        passing = plan_pass(preview.x, preview.y, ahead.x[thin], ahead.y[thin], aim.target, cfg)
        if passing is not None:
            st.pass_stamp = scan.stamp
            if passing.side != "none":
                st.pass_side = passing.side
        return passing

    def _steer(
        self, scan: Scan, p: WallFollowingParams, mu: float, aim: Aim, speed_now: float
    ) -> Steer:
        """PID on the target's bearing, the friction-limited bound, and near a box an arc
        clear of every return."""
        tx, ty = aim.target
        target_distance = math.hypot(tx, ty)
        error = ty / target_distance if target_distance > 1e-9 else 0.0
        raw = self.state.pid.step(error, scan.stamp, p.pid_p, p.pid_i, p.pid_d, p.anti_windup)
        bound = steering_bound(p, self._car, speed_now, TURN_GRIP * mu)
        steering = max(-bound, min(bound, raw))
        if aim.passing is not None or self.state.passing(scan.stamp):
            # Near a box only (in a plain bend at speed the steered arc meets the outer
            # wall within the braking distance, and the line is the driver's to choose):
            # clear for as far as the free-distance term needs to allow the present speed.
            brake = max(mu, 1e-3) * physics.G
            need = speed_now**2 / (2.0 * brake) + p.brake_safety_margin + FREE_DISTANCE_MARGIN
            half = self._car.width / 2.0 + ARC_CLEARANCE
            car = self._car
            steering = clear_steering(aim.ahead, steering, bound, car.wheelbase, half, need)
        self.probe.mark("steering")
        return Steer(raw, steering, bound, error, target_distance)

    def _speed(
        self,
        p: WallFollowingParams,
        mu: float,
        v0: float,
        seen: Perception,
        aim: Aim,
        steer: Steer,
        cap: tuple[SpeedLimit, float] | None = None,
    ) -> SpeedDecision:
        """The lowest of the named speed terms, floored by ``min_speed``, the grip a
        loaded turn leaves for a change applied. A way past an obstacle is one more term,
        under the friction circle like the others: braking hard for a box while turning at
        the limit spins the car into it. With no way past, stopping short of the block
        overrides everything, floor included. ``cap`` (a behaviour's name and limit, e.g.
        following a car) is one more term too, and where it binds the floor does not: a
        car ahead may be slower than the floor."""
        passing = aim.passing
        stop = passing if passing is not None and passing.side == "none" else None
        obstacle = passing.speed if passing is not None and stop is None else math.inf
        a = max(mu, 1e-3) * physics.G
        wheelbase = self._car.wheelbase
        steering = steer.angle
        loaded = physics.lateral_acceleration(v0, steering, wheelbase) > LOADED_SHARE * a
        loss = (
            physics.longitudinal_room(v0, steering, BRAKE_GRIP * mu, wheelbase, BRAKE_FLOOR)
            if loaded
            else math.inf  # unloaded: straight-line braking, and no cap on the change
        )
        grip = Grip(mu, min(BRAKE_SHARE * a, loss))
        terms, free = self._speed_terms(p, grip, seen, aim, steer, obstacle)
        if cap is not None:
            terms[cap[0]] = cap[1]
        limited_by = min(terms, key=terms.__getitem__)
        speed = terms[limited_by]
        adjusted = SpeedAdjust.NONE
        if loaded:
            gain = physics.longitudinal_room(v0, steering, mu, wheelbase, ACCEL_FLOOR)
            if speed < v0 - loss * SCAN_PERIOD:
                speed, adjusted = v0 - loss * SCAN_PERIOD, SpeedAdjust.GRIP
            elif speed > v0 + gain * SCAN_PERIOD:
                speed, adjusted = v0 + gain * SCAN_PERIOD, SpeedAdjust.GRIP
        floor, why = speed_floor(p, free, a)
        if speed < floor and (cap is None or limited_by is not cap[0]):
            speed, limited_by, adjusted = floor, why, SpeedAdjust.NONE
        decision = SpeedDecision(speed, limited_by, terms, adjusted)
        if stop is not None and stop.speed < decision.speed:
            stopped = {**terms, SpeedLimit.OBSTACLE: stop.speed}
            decision = SpeedDecision(stop.speed, SpeedLimit.OBSTACLE, stopped)
        return decision

    def _speed_terms(
        self,
        p: WallFollowingParams,
        grip: Grip,
        seen: Perception,
        aim: Aim,
        steer: Steer,
        obstacle: float,
    ) -> tuple[dict[SpeedLimit, float], float]:
        """Each speed term by name (``obstacle``: what the move past an obstacle allows,
        inf for none), and the free distance along the steered arc (inf when not asked)."""
        curve, preview = seen.curve, aim.preview
        mu = grip.mu
        a = max(mu, 1e-3) * physics.G
        half = half_track_width(curve.left, curve.right)
        terms: dict[SpeedLimit, float] = {SpeedLimit.MAX_SPEED: p.max_speed}
        radius = min(path_radius(curve.left, half), path_radius(curve.right, half))
        terms[SpeedLimit.CORNER] = physics.corner_speed(mu, radius)
        if curve.entry is not None and curve.upper.valid:
            vt = physics.corner_speed(mu, max(MIN_PATH_RADIUS, curve.upper.r - UPPER_OFFSET * half))
            s = max(0.0, curve.entry[0])
            terms[SpeedLimit.BRAKING] = physics.braking_envelope(
                s, vt, grip.brake, p.brake_safety_margin
            )
        if preview.s.shape[0] >= 4:
            ahead = np.maximum(0.0, preview.s - p.brake_safety_margin)
            turn = np.maximum(preview.curvature, 1e-6)
            v2 = TURN_GRIP * mu * physics.G / turn + 2.0 * grip.brake * ahead
            terms[SpeedLimit.PREVIEW] = float(np.sqrt(v2.min()))
        wheelbase = self._car.wheelbase
        if abs(steer.raw) > abs(steer.angle):
            terms[SpeedLimit.STEERING] = physics.corner_speed(
                TURN_GRIP * mu, physics.radius_for_steering(steer.raw, wheelbase)
            )
        if p.emergency_slowdown:
            ratio = steer.target_distance / aim.distance
            if ratio < EMERGENCY_RATIO:
                terms[SpeedLimit.EMERGENCY] = p.max_speed * max(0.3, ratio / EMERGENCY_RATIO)
        free = math.inf  # along the steered arc: for this term and the floor
        if p.emergency_slowdown or p.use_obstacle_avoidance:
            curvature = math.tan(steer.angle) / wheelbase
            free = free_distance(aim.ahead, curvature, self._car.width / 2.0)
        if p.emergency_slowdown and math.isfinite(free):
            room = max(0.0, free - p.brake_safety_margin - FREE_DISTANCE_MARGIN)
            terms[SpeedLimit.FREE_DISTANCE] = math.sqrt(2.0 * a * room)
        if math.isfinite(obstacle):
            terms[SpeedLimit.OBSTACLE] = obstacle
        return terms, free

    def _recover(
        self, scan: Scan, state: VehicleEstimate, request: DriveRequest, aim: Aim
    ) -> DriveRequest:
        """Backing off a block the planner found no way past, when it is time to."""
        ahead = aim.ahead
        back = self.state.recovery.step(
            scan.stamp, state.speed, request, aim.target[1], ahead.x, ahead.y
        )
        if back is None:
            return request
        self.state.pid.reset()  # its integral belongs to driving forward
        return back

    def _target(
        self,
        p: WallFollowingParams,
        curve: CurveInfo,
        walls: Walls,
        points: Points,
        distance: float,
    ) -> tuple[float, float]:
        """The chosen target method, then the outside line before a curve if asked for."""
        if p.target_method == 1:
            tx, ty = tangent_target(curve, distance, p.safety_wall_distance)
        elif p.target_method == 2:
            tx, ty = farthest_target(
                curve, points, distance, p.safety_wall_distance, max(distance, p.max_laser_range)
            )
        else:
            tx, ty = checked_target(walls, centre_target(curve, distance), distance)
        if tx < MIN_TARGET_AHEAD * distance:
            tx, ty = deepest_direction(points, distance)
        if (
            p.advanced_trajectory > 0.0
            and curve.entry is not None
            and 0.0 < curve.entry[0] <= p.advanced_trajectory_distance
        ):
            tx, ty = self._outside_line(p, curve, tx, ty)
        return tx, ty

    @staticmethod
    def _outside_line(
        p: WallFollowingParams, curve: CurveInfo, tx: float, ty: float
    ) -> tuple[float, float]:
        """Move the target toward the outer wall, keeping the safety distance to it."""
        left, right = walls_at(curve, -math.inf)
        outer = right if curve.direction.value == "left" else left
        if not outer.valid:
            return tx, ty
        ox, oy = outer.closest_point(tx, ty)
        gap = math.hypot(ox - tx, oy - ty)
        room = max(0.0, gap - p.safety_wall_distance)
        if gap < 1e-9 or room <= 0.0:
            return tx, ty
        k = p.advanced_trajectory * room / gap
        return tx + (ox - tx) * k, ty + (oy - ty) * k

    def _debug(
        self, seen: Perception, aim: Aim, steer: Steer, decision: SpeedDecision
    ) -> dict[str, Any]:
        """What the HUD draws to show why the car decided as it did."""
        walls, curve = seen.walls, seen.curve
        debug: dict[str, Any] = {
            "left_points": _thin(walls.left_x, walls.left_y),
            "right_points": _thin(walls.right_x, walls.right_y),
            "upper_points": _thin(curve.upper_x, curve.upper_y),
            "left_circle": curve.left.as_dict() if curve.left.valid else None,
            "right_circle": curve.right.as_dict() if curve.right.valid else None,
            "upper_circle": curve.upper.as_dict() if curve.upper.valid else None,
            "curve": curve.direction.value,
            "curve_entry": list(curve.entry) if curve.entry is not None else None,
            "predicted": [aim.distance, 0.0],
            "target": [aim.target[0], aim.target[1]],
            "error": steer.error,
            "steering_limit": steer.bound,
            "speed_limit": decision.speed,
            "limited_by": request_label(decision.limited_by, decision.adjusted),
            "speed_terms": decision.terms,
        }
        if aim.passing is not None:
            debug["obstacle_pass"] = aim.passing.as_dict()
        if seen.rec is not None:
            debug["recognition"] = seen.rec  # a reference: the HUD thins it only if someone watches
        return debug
