"""Following and passing: the racing state machine, as pure functions of one scene.

Everything is measured along the driver's own line (:class:`~carctl.pipeline.guidance.
LineAhead`): ``s`` along it, ``d`` to its left. Each tracked car becomes a :class:`Rival`
at (s, d) with its velocity along and across the line.

- **CRUISE**: nobody close ahead in our lane; the driver drives.
- **FOLLOW**: a car ahead in our lane. The speed is capped so the gap (our front bumper to
  its rear) tends to ``time_gap`` × its speed (never under ``min_gap``), and never above
  what keeps the gap outside the emergency stop's reach, v²/(2 μ g) + its margin: the
  supervisor takes the car ahead for a wall, and following inside that reach would trip it.
  Each scan a pass is planned; when one is safe the car passes.
- **PASS**: the car moves to ``offset`` beside the one passed and overtakes it. A pass is
  safe when, over the pass horizon, the others' predicted positions (constant speed along
  the line, a sideways drift that fades in 0.3 s) leave our car the room of its
  width and ``pass_margin`` beside each of them while the two overlap along the line, our
  side ``wall_margin`` inside the wall where the line is seen, and we are at least
  ``pass_speed_gain`` faster there. The check runs again on every scan; if it fails
  before we are alongside, the pass is abandoned for FOLLOW; alongside, the car keeps its
  side and drops back (ABORT) until it is behind again.
- **RETURN**: once our rear is ``return_gap`` ahead of the passed car's front, back to the
  line at ``offset_rate``, then CRUISE.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from carctl.messages import SpeedLimit
from carctl.params import RacingParams
from carctl.pipeline.guidance import Guidance, LineAhead
from carctl.pipeline.physics import G
from carctl.pipeline.racing.opponents import Seen

DRIFT_TIME = 0.3  # s: a rival's sideways velocity is extrapolated with this fading
MAX_DRIFT = 1.5  # m/s: sideways speeds beyond this are a tracking glitch, not a car
STEP = 0.1  # s between the predicted instants of a pass check
ACCEL = 3.0  # m/s²: how fast our car is assumed to gain speed during a pass
ESTOP_MARGIN = 0.3  # m: the supervisor's estop_margin (its default)
FOLLOW_BUFFER = 0.4  # m kept outside the emergency stop's reach on top of its margin
ENGAGE_TIME = 1.5  # s beyond the time gap within which a car ahead is followed
DROP_BACK = 1.0  # m/s slower than the car alongside while backing out of a pass
LANE_MARGIN = 0.1  # m: two cars whose sides are closer than this share a lane
LANE_EXTRA = 0.05  # m beside a car passed beyond the pass margin
CORRIDOR_MARGIN = 0.05  # m: the stop's side margin (0.02) and a little
WHEELBASE = 0.325  # m, for the arc we steer (the car's; the arc need not be exact)
BRAKING = 2.0  # m/s²: a car ahead decelerating harder than this brakes for a bend
LOSING = 1.0  # m the gap may grow back during a pass before it is given up
PROGRESS = 0.3  # m the gap must shrink by …
STALL_TIME = 2.0  # s: … at least every this long, behind the car passed or alongside it
PASS_TIME_LIMIT = 8.0  # s: a pass not done by then is given up, however it gains
RETRY_AFTER = 1.5  # s after a pass was given up before another starts
BEND_BRAKING = 0.6  # share of μg our car is assumed to brake with for a bend ahead
NOISY_END = 1.5  # m at the far end of a traced line whose curvature is noise
FINISH_GAIN = 0.5  # m/s faster than the car alongside for a blocked pass to be finished
BLIND_HOLD = 0.2  # s a pass in hand is held as it was on scans without the driver's line


class Mode(Enum):
    CRUISE = "cruise"
    FOLLOW = "follow"
    PASS = "pass"
    ABORT = "abort"
    RETURN = "return"


@dataclass(frozen=True)
class CarSize:
    length: float
    width: float


@dataclass(frozen=True)
class Rival:
    """A tracked object on our line: ``s`` ahead (centre to centre), ``d`` left of the
    line, velocity ``vs`` along and ``vd`` across it."""

    id: int
    s: float
    d: float
    vs: float
    vd: float
    moving: bool
    accel: float = 0.0  # along the line, m/s²
    x: float = math.inf  # in our car frame (ahead)
    y: float = 0.0  # … and to the left

    def at(self, t: float) -> tuple[float, float]:
        vd = max(-MAX_DRIFT, min(MAX_DRIFT, self.vd))
        drift = vd * DRIFT_TIME * (1.0 - math.exp(-t / DRIFT_TIME))
        return self.s + max(0.0, self.vs) * t, self.d + drift


@dataclass(frozen=True)
class Scene:
    """One scan as the behaviour sees it."""

    line: LineAhead
    rivals: list[Rival]
    speed: float  # ours, m/s
    s: float  # ours along the line (about 0: the line starts beside the car)
    d: float  # ours across it
    mu: float
    dt: float  # s since the last scan
    stamp: float = 0.0  # s, the scan's time
    pace: float = math.inf  # m/s: what the driver would drive now with the track to itself
    steering: float = 0.0  # rad, ours now
    line_seen: bool = True  # False: the driver traced no line (a stand-in straight one)


@dataclass
class RacingState:
    """What the behaviour keeps from one scan to the next."""

    mode: Mode = Mode.CRUISE
    side: int = 0  # +1 passing on the left, -1 on the right
    rival: int = 0  # the track id followed or passed
    offset: float = 0.0  # m, the offset asked of the driver (moved at offset_rate)
    why: str = ""  # why no pass (FOLLOW) or why one was given up
    since: float = 0.0  # s, when the present pass last gained PROGRESS on the car passed
    best_gap: float = math.inf  # m, the smallest gap to the car passed since it began
    retry_at: float = -math.inf  # s: no new pass before this, after one was given up
    began: float = 0.0  # s, when the present pass began
    line_at: float = -math.inf  # s, the last scan with the driver's own line

    def reset(self) -> None:
        self.mode, self.side, self.rival, self.offset, self.why = Mode.CRUISE, 0, 0, 0.0, ""
        self.since, self.best_gap, self.retry_at = 0.0, math.inf, -math.inf
        self.began, self.line_at = 0.0, -math.inf


@dataclass(frozen=True)
class Decision:
    guidance: Guidance
    leader: Rival | None
    gap: float  # m, bumper to bumper to the car followed (inf: none)
    time_gap: float  # s, that gap at our speed (inf: none)
    notes: dict[str, float | str] = field(default_factory=dict)


def rivals_on(line: LineAhead, seen: list[Seen], line_margin: float = 0.15) -> list[Rival]:
    """The tracks projected on the line; static ones only when inside the track (a stopped
    car, a box), not at its edge (a wall's corner seen as an object)."""
    out = []
    for t in seen:
        s, d = line.project(t.x, t.y)
        k = line.at(s)
        tx, ty = line.tangent(k)
        vs, vd = t.vx * tx + t.vy * ty, -t.vx * ty + t.vy * tx
        accel = t.ax * tx + t.ay * ty
        if not t.moving:
            room = float(line.left[k]) if d > 0.0 else float(line.right[k])
            if abs(d) > room - line_margin:
                continue
            vs = vd = accel = 0.0
        out.append(Rival(t.id, s, d, vs, vd, t.moving, accel, t.x, t.y))
    return out


def stop_gap(speed: float, mu: float) -> float:
    """The gap the emergency stop needs ahead at ``speed``, plus a buffer."""
    return speed * speed / (2.0 * max(mu, 1e-3) * G) + ESTOP_MARGIN + FOLLOW_BUFFER


def follow_speed(gap: float, lead_speed: float, p: RacingParams, mu: float) -> float:
    """The speed that closes the gap toward ``time_gap`` × the leader's speed (at least
    ``min_gap``), and never one whose emergency-stop reach exceeds the gap."""
    want = max(p.min_gap, p.time_gap * lead_speed)
    acc = lead_speed + p.gap_gain * (gap - want)
    return max(0.0, min(acc, safe_speed(gap, mu)))


def safe_speed(gap: float, mu: float) -> float:
    """The fastest speed whose emergency-stop reach stays within ``gap``."""
    room = gap - ESTOP_MARGIN - FOLLOW_BUFFER
    return math.sqrt(2.0 * max(mu, 1e-3) * G * room) if room > 0.0 else 0.0


def lane_cap(scene: Scene, size: CarSize, p: RacingParams, d_ours: float) -> float:
    """The speed limit a car ahead sets while we pass and are not yet ``pass_margin``
    beside it: we may close in, but never into the emergency stop's reach of it (whose
    arcs sweep toward it as we steer across; inf: none ahead)."""
    r = leader_of(scene, size, d_ours, size.width + p.pass_margin)
    gap = math.inf if r is None else _gap_of(scene, r, size)
    along = safe_speed(gap, scene.mu) if 0.0 < gap < math.inf else math.inf  # not alongside
    return min(along, corridor_cap(scene, size))


def corridor_cap(scene: Scene, size: CarSize) -> float:
    """The speed limit of a car ahead in the corridor the emergency stop watches, in our
    own frame: straight on and along the arc we steer. In a bend two cars apart across
    the line can be in line across our nose; the stop takes the other car for a wall."""
    curvature = math.tan(scene.steering) / WHEELBASE
    reach = size.width + CORRIDOR_MARGIN  # both half widths and the stop's side margin
    cap = math.inf
    for r in scene.rivals:
        if r.x <= 0.0:
            continue
        arc_y = 0.5 * curvature * r.x * r.x
        if min(abs(r.y), abs(r.y - arc_y)) < reach:
            cap = min(cap, safe_speed(r.x - size.length, scene.mu))
    return cap


def leader_of(
    scene: Scene,
    size: CarSize,
    d_ours: float,
    lane: float | None = None,
    d_to: float | None = None,
) -> Rival | None:
    """The nearest rival ahead (or alongside, not yet behind) whose centre is within
    ``lane`` (our width and a little) of ours across the line, at ``d_ours`` or anywhere
    on the way from there to ``d_to``."""
    best: Rival | None = None
    lane = size.width + LANE_MARGIN if lane is None else lane
    lo, hi = (d_ours, d_ours) if d_to is None else (min(d_ours, d_to), max(d_ours, d_to))
    for r in scene.rivals:
        ahead = r.s - scene.s
        if ahead < -size.length or abs(r.d - max(lo, min(hi, r.d))) >= lane:
            continue
        if best is None or r.s < best.s:
            best = r
    return best


def pass_room(line: LineAhead, s: float, side: int) -> float:
    """Room from the line to the wall on ``side`` at ``s`` (left for +1)."""
    k = line.at(s)
    return float(line.left[k] if side > 0 else line.right[k])


def pass_offset(rival: Rival, side: int, size: CarSize, p: RacingParams) -> float:
    """Our lateral position beside ``rival``: its side plus our width, the margin and a
    little more, so that we are out of its lane (:func:`lane_cap`) once there."""
    return rival.d + side * (size.width + p.pass_margin + LANE_EXTRA)


@dataclass(frozen=True)
class PassCheck:
    ok: bool
    why: str
    offset: float = 0.0
    closing: float = 0.0


def line_pace(line: LineAhead, s: float) -> float:
    """The slowest the driver would drive on the line from ``s`` on (0 past its end)."""
    k = line.at(max(s, 0.0))
    return float(line.speed[k:].min()) if k < line.speed.shape[0] else 0.0


def may_start(scene: Scene, rival: Rival, size: CarSize, p: RacingParams) -> str:
    """Why a pass of ``rival`` may not start now ("" when it may): the track beside it is
    not seen yet, we are not faster now or on the line ahead, or it brakes (for a bend we
    may not see yet: no pass starts into one)."""
    if rival.s + size.length > scene.line.length:
        return "line not seen beside it"
    v = max(0.0, rival.vs)
    if min(scene.pace, line_pace(scene.line, rival.s)) - v < p.pass_speed_gain:
        return "not faster"
    if rival.accel < -BRAKING:
        return "it brakes"
    return ""


def bend_start(line: LineAhead, slower_than: float) -> float:
    """Arc length where the line first needs a speed below ``slower_than`` on two points
    running (inf: nowhere seen). The line's last NOISY_END metres are left out: a traced
    centre's curvature at its far end is noise (on a straight it dips there on one scan in
    three, never on two points further in)."""
    n = int(np.searchsorted(line.s, line.length - NOISY_END))
    slow = line.speed[:n] < slower_than
    two = np.flatnonzero(slow[:-1] & slow[1:])
    return float(line.s[two[0]]) if two.shape[0] else math.inf


def inside_bend_start(line: LineAhead, side: int, slower_than: float) -> float:
    """Arc length where the line first bends toward ``side`` tightly enough to need a speed
    below ``slower_than`` on two points running (inf: nowhere seen; the noisy far end
    left out, as in :func:`bend_start`). A car on the line cuts toward the inside of a
    bend (WF5 aims at the centre ahead, across the arc), so level with it there the car
    on the inside is squeezed even in a bend neither has to brake for."""
    n = int(np.searchsorted(line.s, line.length - NOISY_END))
    if n < 3:
        return math.inf
    heading = np.unwrap(np.arctan2(np.diff(line.y[:n]), np.diff(line.x[:n])))
    toward = np.zeros(n, dtype=bool)
    toward[1:-1] = side * np.diff(heading) > 0.0
    slow = toward & (line.speed[:n] < slower_than)
    two = np.flatnonzero(slow[:-1] & slow[1:])
    return float(line.s[two[0]]) if two.shape[0] else math.inf


def path_clear(
    scene: Scene, rival: Rival, side: int, size: CarSize, p: RacingParams, start_d: float
) -> PassCheck:
    """Whether moving across from ``start_d`` to beside ``rival`` on ``side`` and driving
    past it keeps clear, over the pass horizon, of every rival's predicted position (by
    our width and half the pass margin while we overlap along the line) and of the wall
    where the line is seen (by ``wall_margin``); and whether we are past it before a bend
    it must brake for, our braking for it included (two cars level into a bend: the one
    outside is squeezed, and the other, following its own line, turns into us). Milder
    bends are passed through: Spielberg's straights are too short for passes otherwise."""
    line = scene.line
    target = pass_offset(rival, side, size, p)
    pace = max(min(scene.pace, line_pace(line, rival.s)), scene.speed)
    closing = pace - max(0.0, rival.vs)
    s, d, v = scene.s, start_d, scene.speed
    steps = max(1, round(p.pass_horizon / STEP))
    half = size.width / 2.0
    lateral = p.offset_rate * STEP
    slow = max(0.0, rival.vs)  # a bend it must brake for: we would have to, level with it
    bend = bend_start(line, slow)
    braking = 2.0 * BEND_BRAKING * max(scene.mu, 1e-3) * G
    past = size.length + p.return_gap
    inside = math.inf
    if p.inside_margin > 0.0:
        inside = inside_bend_start(line, side, min(scene.pace, float(line.speed.max())))
    for i in range(1, steps + 1):
        t = i * STEP
        # Our speed, braking for the bend in time (the other car is taken not to: it
        # gains us nothing we count on).
        before_bend = math.sqrt(slow * slow + braking * max(0.0, bend - s))
        v = min(pace, v + ACCEL * STEP, max(slow, before_bend))
        s += v * STEP
        d += max(-lateral, min(lateral, target - d))
        if s <= line.length and side * d + half + p.wall_margin > pass_room(line, s, side):
            return PassCheck(False, f"no room at {s - scene.s:.1f} m", target, closing)
        ahead = s - rival.at(t)[0]
        if s >= bend and -size.length < ahead < size.length:
            return PassCheck(False, f"level at the bend {bend - scene.s:.1f} m on", target, closing)
        for r in scene.rivals:
            rs, rd = r.at(t)
            overlap = abs(s - rs) < size.length + p.return_gap / 2.0
            cut = p.inside_margin if rs >= inside else 0.0  # it cuts toward us there
            if overlap and abs(d - rd) < size.width + p.pass_margin * 0.5 + cut:
                return PassCheck(False, f"car {r.id} in the way at {t:.1f} s", target, closing)
        if ahead > past:
            break  # past it within the horizon
    return PassCheck(True, "", target, closing)


def _toward(value: float, target: float, step: float) -> float:
    return value + max(-step, min(step, target - value))


def decide(scene: Scene, state: RacingState, size: CarSize, p: RacingParams) -> Decision:
    """One scan of the state machine: the guidance for the driver; ``state`` is updated."""
    step = p.offset_rate * max(scene.dt, 0.0)
    if scene.line_seen:
        state.line_at = scene.stamp
    elif state.mode in _HELD and scene.stamp - state.line_at <= BLIND_HOLD:
        return _blind(scene, state, size)
    if state.mode in (Mode.PASS, Mode.ABORT):
        return _passing(scene, state, size, p, step)
    if state.mode is Mode.RETURN:
        return _returning(scene, state, size, p, step)
    return _cruise_or_follow(scene, state, size, p, step)


_HELD = {Mode.PASS: SpeedLimit.PASS, Mode.ABORT: SpeedLimit.ABORT, Mode.RETURN: SpeedLimit.RETURN}


def _blind(scene: Scene, state: RacingState, size: CarSize) -> Decision:
    """A scan without the driver's line (its walls hidden for a moment, often by the car
    beside us): the pass in hand goes on as it was. The stand-in straight line has no room
    beside it, and judging the pass on it gave passes up when level with the other car,
    the worst place to brake (both cars then braked into the bend side by side)."""
    rival = next((r for r in scene.rivals if r.id == state.rival), None)
    cap = corridor_cap(scene, size)  # in our own frame: no line needed
    if state.mode is Mode.ABORT and rival is not None:
        cap = min(cap, max(0.0, rival.vs - DROP_BACK))
    gap = math.inf if rival is None else _gap_of(scene, rival, size)
    tau = gap / max(scene.speed, 0.1)
    guidance = Guidance(state.offset, cap, _HELD[state.mode])
    return Decision(guidance, rival, gap, tau, {"why": "no line"})


def _free(scene: Scene, state: RacingState, size: CarSize) -> Guidance:
    """No car to follow: the driver's speed, unless a car ahead in our corridor limits it."""
    cap = corridor_cap(scene, size)
    return Guidance(
        state.offset, cap, SpeedLimit.CORRIDOR if math.isfinite(cap) else SpeedLimit.NONE
    )


def _gap_of(scene: Scene, r: Rival, size: CarSize) -> float:
    return r.s - scene.s - size.length


def _cruise_or_follow(
    scene: Scene, state: RacingState, size: CarSize, p: RacingParams, step: float
) -> Decision:
    state.offset = _toward(state.offset, 0.0, step)
    leader = leader_of(scene, size, scene.d, d_to=0.0)  # where we are, and back to the line
    if leader is None:
        state.mode, state.rival = Mode.CRUISE, 0
        return Decision(_free(scene, state, size), None, math.inf, math.inf)
    gap = _gap_of(scene, leader, size)
    tau = gap / max(scene.speed, 0.1)
    engage = max(p.min_gap, (p.time_gap + ENGAGE_TIME) * max(scene.speed, leader.vs))
    if gap > engage + stop_gap(scene.speed, scene.mu):
        state.mode, state.rival = Mode.CRUISE, 0
        return Decision(_free(scene, state, size), leader, gap, tau)
    if state.mode is not Mode.FOLLOW or state.rival != leader.id:
        state.why = ""
    state.mode, state.rival = Mode.FOLLOW, leader.id
    cap = follow_speed(gap, max(0.0, leader.vs), p, scene.mu)
    if p.allow_pass and scene.stamp >= state.retry_at:
        started = _try_pass(scene, state, leader, size, p, step, gap, tau)
        if started is not None:
            return started
    notes: dict[str, float | str] = {"why": state.why}
    cap = min(cap, corridor_cap(scene, size))
    return Decision(Guidance(state.offset, cap, SpeedLimit.FOLLOW), leader, gap, tau, notes)


def _try_pass(
    scene: Scene,
    state: RacingState,
    leader: Rival,
    size: CarSize,
    p: RacingParams,
    step: float,
    gap: float,
    tau: float,
) -> Decision | None:
    """A pass of ``leader`` if one may start and its path is clear (the side with the
    smaller move across first, the side of the last attempt on a tie)."""
    why = may_start(scene, leader, size, p)
    if why:
        state.why = why
        return None
    sides = (state.side, -state.side) if state.side else (1, -1)
    best: PassCheck | None = None
    best_side = 0
    for side in sides:
        check = path_clear(scene, leader, side, size, p, scene.d)
        if not check.ok:
            state.why = check.why
        elif best is None or abs(check.offset - scene.d) < abs(best.offset - scene.d) - 0.05:
            best, best_side = check, side
    if best is None:
        return None
    state.mode, state.side, state.why = Mode.PASS, best_side, ""
    state.since, state.best_gap, state.began = scene.stamp, gap, scene.stamp
    state.offset = _toward(state.offset, best.offset, step)
    notes: dict[str, float | str] = {"closing": round(best.closing, 2)}
    return Decision(_pass_guidance(scene, state, size, p), leader, gap, tau, notes)


def _pass_guidance(scene: Scene, state: RacingState, size: CarSize, p: RacingParams) -> Guidance:
    """Free speed beside the car passed; behind it, in its lane, within the stop's reach."""
    return Guidance(state.offset, lane_cap(scene, size, p, scene.d), SpeedLimit.PASS)


def _aborting(
    scene: Scene, state: RacingState, rival: Rival, size: CarSize, p: RacingParams, step: float
) -> Decision:
    """A pass given up: hold our side, clear of the car if it drifts toward us, and drop
    back until it is far enough ahead to fall in behind it (then follow)."""
    gap = _gap_of(scene, rival, size)
    if gap >= stop_gap(scene.speed, scene.mu):
        state.mode = Mode.FOLLOW
        return _cruise_or_follow(scene, state, size, p, step)
    state.offset = _clear_of(scene, state, rival, size, p, step)
    drop_back = max(0.0, max(0.0, rival.vs) - DROP_BACK)
    tau = gap / max(scene.speed, 0.1)
    return Decision(_capped(scene, state, size, p, drop_back, SpeedLimit.ABORT), rival, gap, tau)


def _give_up(state: RacingState, why: str, stamp: float) -> None:
    state.why = f"gave up: {why}"
    state.retry_at = stamp + RETRY_AFTER


def _passing(
    scene: Scene, state: RacingState, size: CarSize, p: RacingParams, step: float
) -> Decision:
    rival = next((r for r in scene.rivals if r.id == state.rival), None)
    if rival is None:  # lost it (occluded long enough to be dropped): back to the line
        state.mode = Mode.RETURN
        return _returning(scene, state, size, p, step)
    gap = _gap_of(scene, rival, size)
    tau = gap / max(scene.speed, 0.1)
    ahead_of_it = scene.s - rival.s
    if ahead_of_it > size.length + p.return_gap:
        state.mode = Mode.RETURN
        return _returning(scene, state, size, p, step)
    if state.mode is Mode.ABORT:
        return _aborting(scene, state, rival, size, p, step)
    if gap < state.best_gap - PROGRESS:
        state.best_gap, state.since = gap, scene.stamp
    check = path_clear(scene, rival, state.side, size, p, state.offset)
    slow = _too_slow(scene, state, gap)
    if not slow and check.ok:
        state.offset = _toward(state.offset, check.offset, step)
        notes: dict[str, float | str] = {"closing": round(check.closing, 2)}
        guidance = _pass_guidance(scene, state, size, p)
        return Decision(guidance, rival, gap, tau, notes)
    # Not gaining (wherever we are), behind its centre with the way ahead shut, or ahead
    # of its centre but braking for the bend as it does (finishing would be a race side by
    # side into it, a hairpin seen late): give up, holding our side (moving back in now
    # would cut across it) and clear of it if it drifts toward us, dropping back until the
    # gap is the stop's reach again.
    level = scene.speed < max(0.0, rival.vs) + FINISH_GAIN
    if slow or ahead_of_it < 0.0 or level:
        why = slow or (check.why if ahead_of_it < 0.0 else "level, not gaining")
        _give_up(state, why, scene.stamp)
        state.mode = Mode.ABORT
        return _aborting(scene, state, rival, size, p, step)
    # More than half past it and gaining: finishing is safer than braking across its nose.
    state.offset = _toward(state.offset, check.offset, step)
    return Decision(_pass_guidance(scene, state, size, p), rival, gap, tau)


def _too_slow(scene: Scene, state: RacingState, gap: float) -> str:
    """Why the present pass is given up for its pace ("" when it gains well): the gap
    grew back, it has not shrunk by PROGRESS for STALL_TIME, or the pass has lasted
    PASS_TIME_LIMIT. Alongside as much as behind: a car held level for long drifts into
    us, and it knows nothing of our pass."""
    if gap > state.best_gap + LOSING:
        return "falling back"
    if scene.stamp - state.since > STALL_TIME:
        return "not gaining"
    if scene.stamp - state.began > PASS_TIME_LIMIT:
        return "too long"
    return ""


def _clear_of(
    scene: Scene, state: RacingState, rival: Rival, size: CarSize, p: RacingParams, step: float
) -> float:
    """Our offset while holding our side of ``rival``: moved away from it when it comes
    nearer than the pass offset (up to ``wall_margin`` from the wall), never toward it."""
    side = state.side or (1 if state.offset >= rival.d else -1)
    room = pass_room(scene.line, scene.s, side) - size.width / 2.0 - p.wall_margin
    now = side * state.offset
    away = max(now, side * pass_offset(rival, side, size, p))
    return _toward(state.offset, side * max(min(away, room), now), step)


def _capped(
    scene: Scene, state: RacingState, size: CarSize, p: RacingParams, cap: float, why: SpeedLimit
) -> Guidance:
    return Guidance(state.offset, min(cap, lane_cap(scene, size, p, scene.d)), why)


def _returning(
    scene: Scene, state: RacingState, size: CarSize, p: RacingParams, step: float
) -> Decision:
    # Back toward the line, but never closer to a rival still beside us than our width
    # and the margin.
    target = 0.0
    for r in scene.rivals:
        if abs(r.s - scene.s) < size.length + p.return_gap / 2.0:
            side = 1.0 if state.offset >= r.d else -1.0
            allowed = r.d + side * (size.width + p.pass_margin)
            target = max(target, allowed) if side > 0 else min(target, allowed)
    state.offset = _toward(state.offset, target, step)
    if abs(state.offset) < 0.02 and target == 0.0:
        state.mode, state.side, state.rival = Mode.CRUISE, 0, 0
    leader = leader_of(scene, size, state.offset)
    if leader is not None and leader.id != state.rival:
        gap = _gap_of(scene, leader, size)
        cap = min(follow_speed(gap, max(0.0, leader.vs), p, scene.mu), corridor_cap(scene, size))
        tau = gap / max(scene.speed, 0.1)
        return Decision(Guidance(state.offset, cap, SpeedLimit.FOLLOW), leader, gap, tau)
    cap = lane_cap(scene, size, p, scene.d)
    return Decision(Guidance(state.offset, cap, SpeedLimit.RETURN), None, math.inf, math.inf)
