"""Obstacle avoidance for WF5 (``use_obstacle_avoidance``): drive through the free gap.

The seed replaced the wall on the narrower side by a virtual wall through the obstacle's
far edge and fitted circles to it. A circle through a wall with a box-shaped bump fits
neither, so its target jumped and the car had to crawl; and a box standing near a wall
falls into the wall's cluster (DBSCAN joins anything within ``cluster_epsilon``), so it is
never an "obstacle" to begin with. Here the test is geometric and ignores the labels: the
candidate lines are the track centre traced ahead (which follows bends), shifted sideways
by a range of offsets; a line is blocked where a return in a solid voxel — wall, wall
piece or obstacle, noise excluded — comes within half the car plus 5 cm. The returns, not
the voxel centres: those lie up to half a voxel edge off the surface. While the
driver's own line (the one through its target) is clear for the look-ahead, nothing
changes. When it is blocked, the target moves to the middle of the nearest clear band of
offsets (the gap's centre) and the speed is what the sideways move into the band needs:
a move that shifts Δy over the distance s and ends parallel to the line asks 4 Δy v² / s²
of lateral grip, on top of the bend's own where the move is toward its inside. A pass
keeps to the side it started on (the driver remembers it): past a box in the middle of
the track both gaps are about as near the driver's line, and the choice would flip from
scan to scan. Where no line is clear, the car stops before the obstacle, aiming along
the side it was passing on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from carctl.messages import FloatArray
from carctl.pipeline import physics
from carctl.pipeline.voxels import BoolArray

STEP = 0.1
"""m between the points of a candidate line (a box face cannot slip between two of them)."""

RETURN_SPACING = 0.04
"""m of surface between the returns the planner tests lines against (see ``thin_returns``)."""

CLEARANCE = 0.05
"""m kept between the car's side and a return: the returns are where the surface is (to a
centimetre or two of range noise), so a little on top of the car's half width suffices."""


MAX_OFFSET = 1.5
OFFSET_STEP = 0.02
"""Candidate offsets from the track centre, m: at most ±1.5 m, and within the walls."""

CURVATURE_BASE = 1.0
"""m of line a pass line's curvature is measured over."""

PASS_BRAKE_SHARE = 0.5
"""Share of the pass's lateral grip it plans to brake with for a tighter part ahead."""

MIN_SHIFT_DISTANCE = 0.3
"""m: the shortest distance a sideways move is spread over when computing its speed."""


@dataclass(frozen=True)
class Pass:
    """The line around what blocks the driver's own; coordinates in the car frame."""

    side: str  # "left" or "right" of the driver's line, "none" when no line is clear
    offset: float  # m left of the track centre
    blocked_at: float  # m along the driver's line to the first voxel in its way
    free: float  # m the chosen line is clear for
    target: tuple[float, float]
    speed: float  # m/s the move allows

    def as_dict(self) -> dict[str, object]:
        return {
            "side": self.side,
            "offset": self.offset,
            "blocked_at": self.blocked_at,
            "free": self.free,
            "target": list(self.target),
            "speed": self.speed,
        }


@dataclass(frozen=True)
class Line:
    """A polyline resampled every ``STEP``: points, arc length, unit tangents and normals."""

    x: FloatArray
    y: FloatArray
    s: FloatArray
    tx: FloatArray
    ty: FloatArray

    @property
    def nx(self) -> FloatArray:
        return -self.ty  # the normal points left of the direction of travel

    @property
    def ny(self) -> FloatArray:
        return self.tx


def resample(x: FloatArray, y: FloatArray, length: float) -> Line | None:
    """``x, y`` every ``STEP`` up to ``length``, or ``None`` for fewer than two points."""
    if x.shape[0] < 2:
        return None
    s_in = np.zeros(x.shape[0])
    np.cumsum(np.hypot(x[1:] - x[:-1], y[1:] - y[:-1]), out=s_in[1:])
    total = min(float(s_in[-1]), length)
    if total < 2.0 * STEP:
        return None
    s = np.arange(0.0, total + 1e-9, STEP)
    px, py = np.interp(s, s_in, x), np.interp(s, s_in, y)
    dx, dy = _differences(px), _differences(py)
    norm = np.maximum(np.hypot(dx, dy), 1e-12)
    return Line(px, py, s, dx / norm, dy / norm)


def _differences(v: FloatArray) -> FloatArray:
    """``np.gradient(v)`` for at least two points: central differences inside, one-sided
    at the ends. Written out: a quarter of ``np.gradient``'s time on a line's 40 points."""
    out = np.empty_like(v)
    out[1:-1] = (v[2:] - v[:-2]) / 2.0
    out[0] = v[1] - v[0]
    out[-1] = v[-1] - v[-2]
    return out


def blocked_bands(
    line: Line, sx: FloatArray, sy: FloatArray, radius: float, offsets: FloatArray
) -> FloatArray:
    """For each offset, the arc length at which that shifted line is first blocked (inf
    when clear). A return at along-distance a and lateral l from a centre point blocks the
    offsets within sqrt(r² − a²) of l there — so every (point, return) pair near each other
    gives one interval, which covers a run of the sorted offsets."""
    first = np.full(offsets.shape[0], np.inf)
    n_returns = sx.shape[0]
    if n_returns == 0:
        return first
    dx = sx[None, :] - line.x[:, None]
    dy = sy[None, :] - line.y[:, None]
    along = dx * line.tx[:, None] + dy * line.ty[:, None]
    near = (np.abs(along) < radius).ravel().nonzero()[0]  # row-major: (point, return) pairs
    if near.shape[0] == 0:
        return first
    m_idx = near // n_returns
    along_near = along.ravel()[near]
    lateral = dx.ravel()[near] * line.nx[m_idx] + dy.ravel()[near] * line.ny[m_idx]
    half = np.sqrt(radius * radius - along_near**2)
    order = np.argsort(offsets, kind="stable")
    sorted_offsets = offsets[order]
    lo = np.searchsorted(sorted_offsets, lateral - half, side="right")
    hi = np.searchsorted(sorted_offsets, lateral + half, side="left")
    # Most pairs are a wall beside the line, covering no candidate offset: drop them.
    useful = hi > lo
    if not bool(useful.any()):
        return first
    m_idx, lo, hi = m_idx[useful], lo[useful], hi[useful]
    # Which offsets each centre point's intervals cover, as a difference array summed
    # along the offsets (a few thousand cells), rather than an offset-by-interval scatter
    # of the minimum: 0.27 → 0.14 ms with offsets across ±1 m.
    n_points, width = line.x.shape[0], offsets.shape[0] + 1
    steps = np.bincount(m_idx * width + lo, minlength=n_points * width)
    steps -= np.bincount(m_idx * width + hi, minlength=n_points * width)
    covered = np.cumsum(steps.reshape(n_points, width), axis=1)[:, :-1] > 0
    best = np.where(covered, line.s[:, None], np.inf).min(axis=0)
    first[order] = best
    return first


def thin_returns(x: FloatArray, y: FloatArray, spacing: float) -> BoolArray:
    """Mask keeping one return per ``spacing`` of surface, walking the scan in beam order.

    Near the car the beams fall 1 cm apart on a wall; every pair of them costs the line
    test as much as a voxel does, yet a line that passes two returns 4 cm apart by the
    clearance passes the surface between them by all but a millimetre of it.
    """
    n = x.shape[0]
    keep = np.ones(n, dtype=np.bool_)
    if n < 2:
        return keep
    walked = np.cumsum(np.hypot(x[1:] - x[:-1], y[1:] - y[:-1]))
    bucket = np.floor(walked / spacing)
    # The first return starts bucket 0; each later one is kept where its bucket changes.
    keep[1] = bucket[0] != 0.0
    keep[2:] = bucket[1:] != bucket[:-1]
    return keep


def chord_block(
    tx: float, ty: float, sx: FloatArray, sy: FloatArray, radius: float, front: float
) -> float:
    """Distance along the straight path from the car to (tx, ty) to the first voxel within
    ``radius`` of it (inf when clear): the car steers toward its target, so it sweeps this
    chord before it ever reaches the line beyond."""
    length = math.hypot(tx, ty)
    if length < 1e-6 or sx.shape[0] == 0:
        return math.inf
    ux, uy = tx / length, ty / length
    along = sx * ux + sy * uy
    lateral = np.abs(sy * ux - sx * uy)
    hit = (sx > front) & (along > 0.0) & (along < length) & (lateral < radius)
    return float(along[hit].min()) if bool(hit.any()) else math.inf


def _offset_at(line: Line, px: float, py: float) -> tuple[int, float]:
    """Index of the line point nearest (px, py) and the point's offset left of it."""
    k = int(((line.x - px) ** 2 + (line.y - py) ** 2).argmin())
    off = (px - line.x[k]) * line.nx[k] + (py - line.y[k]) * line.ny[k]
    return k, float(off)


@dataclass(frozen=True)
class PassConfig:
    """What the planner is told besides the centre line, the returns and the target.

    ``mu`` and ``grip``: the friction the driver assumes and the share of it a pass may
    turn with; ``stop_margin``: m kept before a block; ``horizon``: m of line looked at;
    ``half_width``: half the track's width at the car; ``front``: the bumper's x in the
    car frame; ``keep``: the side of a pass already under way ("left", "right" or "")."""

    mu: float
    car_width: float
    horizon: float
    grip: float
    stop_margin: float
    half_width: float
    front: float = 0.0
    keep: str = ""


def plan_pass(
    centre_x: FloatArray,
    centre_y: FloatArray,
    solid_x: FloatArray,
    solid_y: FloatArray,
    target: tuple[float, float],
    cfg: PassConfig,
) -> Pass | None:
    """The line to take instead of the driver's, or ``None`` while the driver's is clear.

    The driver's way is the chord from the car to its target, then the line parallel to
    the centre through the target; a line is blocked where a return comes within half the
    car plus ``CLEARANCE``. What stands beside or behind the bumper (``cfg.front``) is
    being passed, not run into. Candidates stay within half the track's width at the car
    less the car's half and the clearance: a line beyond a wall meets no return and would
    look clear. A gap on the side the car is already passing on (``cfg.keep``) wins over a
    nearer one on the other side, so a box in the middle of the track, whose two gaps are
    about as near the driver's line, is not passed left and right on alternate scans. With
    no line clear, the car brakes toward the line blocked farthest on that side: a box in a
    corner, half seen, opens a gap on one scan and closes it on the next, and swerving
    toward the other side's line between them ends in the box.
    """
    mu, car_width, horizon, grip = cfg.mu, cfg.car_width, cfg.horizon, cfg.grip
    stop_margin, half_width, front, keep = cfg.stop_margin, cfg.half_width, cfg.front, cfg.keep
    line = resample(centre_x, centre_y, horizon)
    if line is None:
        return None  # no centre traced: one wall unseen; the free-distance term remains
    ahead = line.x > front
    if int(np.count_nonzero(ahead)) < 2:
        return None
    line = Line(line.x[ahead], line.y[ahead], line.s[ahead], line.tx[ahead], line.ty[ahead])
    radius = car_width / 2.0 + CLEARANCE
    k_t, own = _offset_at(line, *target)
    limit = min(MAX_OFFSET, max(0.0, half_width - radius))
    offsets = np.arange(-limit, limit + 1e-9, OFFSET_STEP)
    firsts = blocked_bands(line, solid_x, solid_y, radius, np.append(offsets, own))
    reach = float(line.s[-1])
    blocked_at = min(float(firsts[-1]), chord_block(*target, solid_x, solid_y, radius, front))
    if blocked_at > reach:
        return None  # the driver's way is clear as far as the track is seen
    firsts = firsts[:-1]
    a = max(mu, 1e-3) * physics.G
    _, car_offset = _offset_at(line, 0.0, 0.0)
    clear = firsts > reach
    if bool(clear.any()):
        # Bands of consecutive clear offsets, those on the ``keep`` side first, then nearest
        # the driver's line; the first whose middle the car can also reach straight from
        # where it is.
        padded = np.zeros(clear.shape[0] + 2, dtype=np.int8)
        padded[1:-1] = clear
        edges = padded[1:] - padded[:-1]
        starts, ends = (edges == 1).nonzero()[0], (edges == -1).nonzero()[0] - 1
        lo, hi = offsets[starts], offsets[ends]
        distance = _band_distance(lo, hi, own)
        other_side = ~_on_side(0.5 * (lo + hi), own, keep)
        for band in np.lexsort((distance, other_side)).tolist():
            chosen = float(0.5 * (lo[band] + hi[band]))
            point = _point(line, k_t, chosen)
            if chord_block(*point, solid_x, solid_y, radius, front) < math.inf:
                continue
            # The car must get into the gap, not to its middle: a car already inside the
            # band needs no sideways move, whatever the target's last centimetres ask.
            shift = float(_band_distance(lo[band : band + 1], hi[band : band + 1], car_offset)[0])
            spread = max(blocked_at, MIN_SHIFT_DISTANCE)
            speed = _pass_speed(line, chosen, chosen - car_offset, shift, spread, grip * a)
            side = "left" if chosen > own else "right"
            return Pass(side, chosen, blocked_at, math.inf, point, speed)
    # No band usable (offsets always holds at least the centre line, 0 ≤ limit): the
    # line blocked farthest, on the kept side if there is one.
    pool = _on_side(offsets, own, keep)
    if not bool(pool.any()):
        pool = np.ones(offsets.shape[0], dtype=np.bool_)
    best = int(np.flatnonzero(pool)[np.argmax(firsts[pool])])
    free = float(firsts[best])
    if not math.isfinite(free):  # clear itself, but its chord was blocked
        free = blocked_at
    room = max(0.0, min(free, blocked_at) - stop_margin)
    offset = float(offsets[best])
    k = min(k_t, int(np.searchsorted(line.s, free)))
    return Pass("none", offset, blocked_at, free, _point(line, k, offset), math.sqrt(2 * a * room))


def turning(line: Line, offset: float) -> FloatArray:
    """Signed curvature (1/m, left > 0) of ``line`` shifted ``offset`` left, at its points.

    The heading is differenced over ``CURVATURE_BASE``: the traced centre bends only at
    its points, 0.5 m apart, so the resampled line's own neighbours give spikes. A line
    on a bend's inside turns tighter than the centre, one outside wider.
    """
    heading = _unwrapped(np.arctan2(line.ty, line.tx))
    base = 0.5 * CURVATURE_BASE
    ahead = np.interp(line.s + base, line.s, heading)
    behind = np.interp(line.s - base, line.s, heading)
    length = np.minimum(line.s + base, line.s[-1]) - np.maximum(line.s - base, line.s[0])
    k = (ahead - behind) / np.maximum(length, STEP)
    return np.asarray(k / np.maximum(1.0 - k * offset, 0.1), dtype=np.float64)


def _unwrapped(heading: FloatArray) -> FloatArray:
    """``np.unwrap(heading)``. A line's tangents turn a few degrees between its points, so
    its headings jump by 2π only where it points backward across ±π; without a jump,
    unwrapping only adds zeros, and its general machinery took a third of the pass
    speed's time. (The zeros would turn a -0.0 into 0.0; -0.0 == 0.0 downstream.)"""
    step = heading[1:] - heading[:-1]
    if float(np.abs(step).max(initial=0.0)) < math.pi:
        return heading
    return np.asarray(np.unwrap(heading), dtype=np.float64)


def _pass_speed(
    line: Line, offset: float, towards: float, shift: float, spread: float, lateral: float
) -> float:
    """The speed at which the car can move ``shift`` sideways (toward the sign of
    ``towards``) over ``spread`` and follow the line at ``offset`` there, with ``lateral``
    m/s² of grip. The move is two arcs, into it and out again so that the car runs along
    the line at the box: each of length s/2 shifts Δy/2 = (s/2)² / (2 R), so 1/R = 4 Δy / s²
    (one arc, Δy = s² / (2 R), is half that and ends pointing across the line: traced on
    Spielberg placement 6, a pass 0.6 m into a left bend's inside allowed 5.4 m/s the car
    could not turn at, and it hit the box head-on). That curvature adds to the line's own
    where both turn the same way (into a bend's inside) — the centre line's curvature
    alone, which the speed law knows, undersells a pass on the inside. Farther ahead the
    car may still brake to what the line asks there."""
    k_shift = 0.0 if shift < 1e-3 else math.copysign(4.0 * shift / spread**2, towards)
    near = line.s <= spread
    if not bool(near.any()):
        return math.inf
    k = np.abs(turning(line, offset)[near] + k_shift)
    if float(k.max()) < 1e-6:
        return math.inf
    v2 = lateral / np.maximum(k, 1e-6) + 2.0 * PASS_BRAKE_SHARE * lateral * line.s[near]
    return float(math.sqrt(float(v2.min())))


def _on_side(offsets: FloatArray, own: float, keep: str) -> BoolArray:
    """Which ``offsets`` lie on the ``keep`` side of the driver's line ``own``; all of them
    when no side is kept."""
    if keep not in ("left", "right"):
        return np.ones(offsets.shape[0], dtype=np.bool_)
    return np.asarray((offsets > own) == (keep == "left"), dtype=np.bool_)


def _band_distance(lo: FloatArray, hi: FloatArray, offset: float) -> FloatArray:
    """How far ``offset`` lies outside each band of offsets [lo, hi] (0 inside it)."""
    return np.asarray(np.maximum(0.0, np.maximum(lo - offset, offset - hi)), dtype=np.float64)


def _point(line: Line, k: int, offset: float) -> tuple[float, float]:
    k = max(0, min(k, line.x.shape[0] - 1))
    return (float(line.x[k] + offset * line.nx[k]), float(line.y[k] + offset * line.ny[k]))
