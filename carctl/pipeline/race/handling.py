"""The car's steady-state handling: what steering a turn takes, how the body slips in it,
and how much of each axle's grip a combination of cornering and accelerating uses.

The same single-track picture as the simulator's model (and the real car's: the tyre
figures are the car's, in ``[sim.tyres]``): each axle's force is bounded by a friction
circle of radius μ times its load, the rear's ``rear_grip`` times larger; accelerating
moves load from the front to the rear (m·a·h/L), braking the other way; the drive (4WD)
and the brakes share their force between the axles by load. In a steady turn the front
carries m·a_y·l_r/L sideways and the rear m·a_y·l_f/L, and each tyre's slip angle follows
its lateral force through the linear stiffness up to a short knee before the limit
(a super-ellipse of exponent 8: F = F_max·x / (1 + x⁸)^⅛ with x = C·α / F_max).

Two things follow that a kinematic controller misses at the limit:

* the rear tyres slip, so the body points into the turn: its velocity lies
  β = l_r·κ − α_r off its heading (−5° at 0.8 g here). A tracker that aims the heading
  at the line drifts outward by about look-ahead × β;
* the steering a turn takes is L·κ plus the front slip less the rear slip, which grows
  steeply toward the front's limit (the MAP controller's steady-state lookup);

and one a plain friction circle misses: accelerating out of a bend unloads the front, whose
circle shrinks while the lateral force it must carry stays the same.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from carctl.config import CarConfig, SimConfig
from carctl.messages import FloatArray

G = 9.81

KNEE = 8.0
"""Exponent of the tyres' super-ellipse knee (as the simulator's tyre model)."""

TABLE_TOP_SPEED = 12.0
TABLE_SPEED_STEP = 0.25
"""m/s: the braking table's speeds (the car's top speed is 10.1 m/s)."""

KINEMATIC_BELOW = 1.0
"""m/s: below this the model is the kinematic bicycle (slip angles mean nothing)."""

MAX_USE = 0.995
"""Share of the circle the inverse tyre is asked for at most (the slip grows without bound
toward the limit)."""


@dataclass(frozen=True)
class Steady:
    """A steady turn: the front wheel angle it takes and the body's slip angle (rad)."""

    steering: float
    body_slip: float
    front_use: float  # share of the front circle used
    rear_use: float


@dataclass(frozen=True)
class Handling:
    """Steady-state single-track model of the car at friction ``mu``."""

    mass: float
    lf: float  # m, centre of mass to the front axle
    lr: float  # m, to the rear axle
    cg_height: float
    stiffness_front: float  # lateral force per load per rad of slip
    stiffness_rear: float
    rear_grip: float
    yaw_inertia: float
    mu: float
    rolling: float = 0.0  # m/s² the tyres give against rolling resistance
    drag: float = 0.0  # 1/m: and against drag, drag · v²

    @classmethod
    def of(cls, car: CarConfig, sim: SimConfig, mu: float) -> Handling:
        tyres = sim.tyres
        return cls(
            mass=car.mass,
            lf=car.cg_to_front_axle,
            lr=car.wheelbase - car.cg_to_front_axle,
            cg_height=tyres.cg_height,
            stiffness_front=tyres.cornering_stiffness_front,
            stiffness_rear=tyres.cornering_stiffness_rear,
            rear_grip=tyres.rear_grip,
            yaw_inertia=tyres.yaw_inertia,
            mu=mu,
            rolling=sim.rolling_resistance,
            drag=sim.drag,
        )

    def tyre_accel(self, net: float, speed: float) -> float:
        """The tyres' longitudinal acceleration behind a net ``net`` at ``speed``."""
        return net + self.rolling + self.drag * speed * speed

    @property
    def wheelbase(self) -> float:
        return self.lf + self.lr

    def loads(self, a_long: float) -> tuple[float, float]:
        """Front and rear axle loads (N) while accelerating at ``a_long`` (m/s², + forward)."""
        m, L = self.mass, self.wheelbase
        shift = m * a_long * self.cg_height / L
        front = m * G * self.lr / L - shift
        rear = m * G * self.lf / L + shift
        return max(0.05 * m * G * self.lr / L, front), max(0.05 * m * G * self.lf / L, rear)

    def usage(self, a_lat: float, a_long: float) -> tuple[float, float]:
        """Share of the front and the rear friction circle a steady ``a_lat`` and ``a_long``
        (the tyres' total, resistance included) use."""
        m, L = self.mass, self.wheelbase
        wf, wr = self.loads(a_long)
        total = wf + wr
        fx_f, fx_r = m * a_long * wf / total, m * a_long * wr / total
        fy_f, fy_r = m * a_lat * self.lr / L, m * a_lat * self.lf / L
        cap_f, cap_r = self.mu * wf, self.mu * self.rear_grip * wr
        return math.hypot(fy_f, fx_f) / cap_f, math.hypot(fy_r, fx_r) / cap_r

    def steady(self, speed: float, kappa: float, a_long: float = 0.0) -> Steady:
        """The steady turn of curvature ``kappa`` (1/m, + left) at ``speed`` (m/s) while the
        body speeds up at ``a_long`` (m/s², its own frame: braking < 0).

        The load moves with the body's acceleration; the tyres' longitudinal force also
        holds the resistances and the cornering drag (the lateral forces lean back against
        the velocity by the body slip)."""
        m, L = self.mass, self.wheelbase
        a_lat = speed * speed * kappa
        wf, wr = self.loads(a_long)
        total = wf + wr
        fy_f, fy_r = m * a_lat * self.lr / L, m * a_lat * self.lf / L
        drag = self.rolling + self.drag * speed * speed
        slip = steering = 0.0
        use_f = use_r = 0.0
        for _ in range(2):  # the cornering drag needs the slip, which needs the drive
            a_tyre = a_long + drag + abs(a_lat * math.sin(slip)) + fy_f * abs(steering) / m
            fx_f, fx_r = m * a_tyre * wf / total, m * a_tyre * wr / total
            alpha_f, use_f = _slip(fy_f, self.mu * wf, fx_f, self.stiffness_front * wf)
            alpha_r, use_r = _slip(
                fy_r, self.mu * self.rear_grip * wr, fx_r, self.stiffness_rear * wr
            )
            # Rear axle velocity angle −α_r off the body; the body's (at the centre of
            # mass) is then atan(l_r κ − tan α_r); the front wheel points α_f beyond the
            # front axle's.
            lateral = self.lr * kappa - math.tan(alpha_r)
            steering = alpha_f + math.atan(lateral + self.lf * kappa)
            slip = math.atan(lateral)
        return Steady(steering, slip, use_f, use_r)

    def lateral_step(
        self, vy: float, r: float, speed: float, steering: float, a_long: float, dt: float
    ) -> tuple[float, float]:
        """Sideslip velocity and yaw rate ``dt`` later (semi-implicit Euler of the single
        track with these tyres; the kinematic bicycle below walking pace)."""
        m, L = self.mass, self.wheelbase
        if speed < KINEMATIC_BELOW:
            r_kin = speed * math.tan(steering) / L
            return r_kin * self.lr, r_kin
        wf, wr = self.loads(a_long)
        a_tyre = self.tyre_accel(a_long, speed)
        fx_f, fx_r = m * a_tyre * wf / (wf + wr), m * a_tyre * wr / (wf + wr)
        alpha_f = steering - math.atan2(vy + self.lf * r, speed)
        alpha_r = -math.atan2(vy - self.lr * r, speed)
        fy_f = _force(self.stiffness_front * wf * alpha_f, self.mu * wf, fx_f)
        fy_r = _force(self.stiffness_rear * wr * alpha_r, self.mu * self.rear_grip * wr, fx_r)
        c, s = math.cos(steering), math.sin(steering)
        front = fx_f * s + fy_f * c
        vy_new = vy + ((front + fy_r) / m - speed * r) * dt
        r_new = r + (self.lf * front - self.lr * fy_r) / self.yaw_inertia * dt
        return vy_new, r_new

    def yaw_growth(self, speed: float, a_lat: float, a_long: float) -> float:
        """How fast (1/s) a yaw disturbance grows at this operating point: the larger real
        part of the eigenvalues of the linearised sideslip and yaw-rate dynamics, with each
        axle's tangent cornering stiffness there (< 0: it dies away).

        Braking moves load to the front: its stiffness grows, the rear's shrinks, and past
        a critical speed the car turns unstable (oversteer); near the rear's limit its
        stiffness falls steeply, which makes it worse. The car then spins out of a bend
        it brakes into."""
        return float(self.yaw_growth_grid(np.array(speed), np.array(a_lat), np.array(a_long)))

    def yaw_growth_grid(
        self, speed: FloatArray, a_lat: FloatArray, a_long: FloatArray
    ) -> FloatArray:
        """:meth:`yaw_growth` element-wise on arrays."""
        m, L, g = self.mass, self.wheelbase, G
        shift = m * a_long * self.cg_height / L
        wf = np.maximum(0.05 * m * g * self.lr / L, m * g * self.lr / L - shift)
        wr = np.maximum(0.05 * m * g * self.lf / L, m * g * self.lf / L + shift)
        total = wf + wr
        cf = _tangent(m * a_lat * self.lr / L, self.mu * wf, m * a_long * wf / total)
        cr = _tangent(
            m * a_lat * self.lf / L, self.mu * self.rear_grip * wr, m * a_long * wr / total
        )
        cf = cf * self.stiffness_front * wf
        cr = cr * self.stiffness_rear * wr
        v = np.maximum(speed, 0.5)
        inertia = self.yaw_inertia
        a11 = -(cf + cr) / (m * v)
        a12 = -v - (self.lf * cf - self.lr * cr) / (m * v)
        a21 = -(self.lf * cf - self.lr * cr) / (inertia * v)
        a22 = -(self.lf**2 * cf + self.lr**2 * cr) / (inertia * v)
        trace = a11 + a22
        det = a11 * a22 - a12 * a21
        disc = trace * trace - 4.0 * det
        root = np.sqrt(np.maximum(disc, 0.0))
        out: FloatArray = np.where(disc >= 0.0, 0.5 * (trace + root), 0.5 * trace)
        return out

    def cornering_drag(self, a_lat: float) -> float:
        """m/s² the tyres' lateral force takes from the speed in a steady turn: it leans back
        against the velocity by the body slip, about the rear's slip angle."""
        m, L = self.mass, self.wheelbase
        _, wr = self.loads(0.0)
        alpha_r, _ = _slip(
            m * a_lat * self.lf / L, self.mu * self.rear_grip * wr, 0.0, self.stiffness_rear * wr
        )
        return abs(a_lat * math.sin(alpha_r))

    def grip_table(
        self,
        share: float,
        growth: Stability,
        brake_share: float | None = None,
        step: float = 0.1,
    ) -> GripTable:
        """How much turning, accelerating and braking the tyres allow at each speed, with
        neither axle past ``share`` of its circle: the largest lateral acceleration whose
        turn the tyres can hold at that speed (against the resistances and the cornering
        drag); the drive beside each lateral acceleration; the braking, within
        ``brake_share`` (braking into a bend at the limit leaves nothing to catch a late
        car with) and no harder than keeps a yaw disturbance growing slower than
        ``growth`` allows at that lateral acceleration."""
        speeds = np.arange(0.0, TABLE_TOP_SPEED + 1e-9, TABLE_SPEED_STEP)

        limit = np.array([self._lateral_limit(float(v), share) for v in speeds])
        lat = np.arange(0.0, float(limit.max()) + step, step)
        accel = np.array([self._room(float(y), share, 1.0) for y in lat])
        bshare = share if brake_share is None else brake_share
        brake_grip = np.array([self._room(float(y), bshare, -1.0) for y in lat])
        corner = np.array([self.cornering_drag(float(y)) for y in lat])
        # Bisection on every cell at once: the stable braking at each (speed, a_lat).
        vv, yy = np.meshgrid(speeds, lat, indexing="ij")
        lo, hi = np.zeros_like(vv), np.broadcast_to(brake_grip, vv.shape).copy()
        bound = growth.bound(yy)
        ok_hi = self.yaw_growth_grid(vv, yy, -hi) <= bound
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            ok = self.yaw_growth_grid(vv, yy, -mid) <= bound
            lo = np.where(ok, mid, lo)
            hi = np.where(ok, hi, mid)
        brake = np.where(ok_hi, np.broadcast_to(brake_grip, vv.shape), lo)
        return GripTable(step, TABLE_SPEED_STEP, limit, accel, brake, corner)

    def _lateral_limit(self, speed: float, share: float) -> float:
        """The largest lateral acceleration whose turn the tyres hold at ``speed``."""

        def holds(a_lat: float) -> bool:
            hold = self.tyre_accel(0.0, speed) + self.cornering_drag(a_lat)
            return max(self.usage(a_lat, hold)) <= share

        return _largest(holds, 0.0, 4.0 * G)

    def _room(self, a_lat: float, share: float, sign: float) -> float:
        """The largest acceleration (``sign`` +1) or deceleration (−1) beside ``a_lat``."""
        return _largest(lambda a: max(self.usage(a_lat, sign * a)) <= share, 0.0, 4.0 * G)


@dataclass(frozen=True)
class Stability:
    """How fast (1/s) a yaw disturbance may grow while braking: ``straight`` with no
    lateral acceleration (nothing excites it; the steering catches it), ``turning`` from
    ``blend`` m/s² of lateral acceleration on (braking into a bend must leave the car
    well damped), linear between."""

    straight: float
    turning: float
    blend: float = 3.0

    def bound(self, a_lat: FloatArray) -> FloatArray:
        share = np.minimum(1.0, np.abs(a_lat) / self.blend)
        out: FloatArray = self.straight + (self.turning - self.straight) * share
        return out


@dataclass(frozen=True)
class GripTable:
    """What the tyres allow (m/s²), tabulated every ``speed_step`` m/s and every ``step``
    m/s² of lateral acceleration: the largest lateral acceleration held at each speed, the
    drive (tyre force) beside each lateral acceleration, the braking at each speed and
    lateral acceleration (bounded by the yaw stability too), the cornering drag."""

    step: float
    speed_step: float
    lateral_limit: FloatArray  # (speed rows,)
    accel: FloatArray  # (lateral rows,)
    brake: FloatArray  # (speed rows, lateral rows)
    corner: FloatArray  # (lateral rows,)

    def lateral_max(self, speed: FloatArray) -> FloatArray:
        """The largest lateral acceleration the tyres hold at each of ``speed``."""
        grid = np.arange(len(self.lateral_limit)) * self.speed_step
        out: FloatArray = np.interp(speed, grid, self.lateral_limit)
        return out

    def room(self, a_lat: float, speed: float) -> tuple[float, float]:
        """The tyres' drive and braking room at ``a_lat`` and ``speed`` (linear between
        rows; none past the largest lateral acceleration of the speed)."""
        a = abs(a_lat)
        k = min(int(max(speed, 0.0) / self.speed_step + 0.5), len(self.lateral_limit) - 1)
        if a >= float(self.lateral_limit[k]):
            return 0.0, 0.0
        x = a / self.step
        i = min(int(x), len(self.accel) - 1)
        j = min(i + 1, len(self.accel) - 1)
        f = x - i
        acc = float(self.accel[i]) * (1.0 - f) + float(self.accel[j]) * f
        row = self.brake[k]
        brk = float(row[i]) * (1.0 - f) + float(row[j]) * f
        return acc, brk

    def cornering_drag(self, a_lat: float) -> float:
        x = min(abs(a_lat) / self.step, len(self.corner) - 1.0)
        i = int(x)
        j = min(i + 1, len(self.corner) - 1)
        return float(self.corner[i]) * (1.0 - (x - i)) + float(self.corner[j]) * (x - i)


def _tangent(fy: FloatArray, cap: FloatArray, fx: FloatArray) -> FloatArray:
    """Tangent cornering stiffness at lateral force ``fy`` beside ``fx``, as a share of the
    linear stiffness: dF/dα of the super-ellipse knee."""
    available = np.sqrt(np.maximum(cap * cap - fx * fx, (0.05 * cap) ** 2))
    u = np.minimum(MAX_USE, np.abs(fy) / available)
    x = u / (1.0 - u**KNEE) ** (1.0 / KNEE)
    out: FloatArray = (1.0 + x**KNEE) ** (-(KNEE + 1.0) / KNEE)
    return out


def _force(linear: float, cap: float, fx: float) -> float:
    """Lateral force of a tyre whose linear force would be ``linear``: flat at what the
    friction circle leaves beside ``fx`` (the super-ellipse knee)."""
    available = math.sqrt(max(cap * cap - fx * fx, (0.05 * cap) ** 2))
    x = linear / available
    return float(available * x / (1.0 + x**KNEE) ** (1.0 / KNEE))


def _slip(fy: float, cap: float, fx: float, stiffness: float) -> tuple[float, float]:
    """The slip angle at which a tyre gives lateral force ``fy`` beside ``fx``, and the share
    of its circle it then uses."""
    available = math.sqrt(max(cap * cap - fx * fx, (0.05 * cap) ** 2))
    u = min(MAX_USE, abs(fy) / available)
    x = u / (1.0 - u**KNEE) ** (1.0 / KNEE)
    return math.copysign(x * available / stiffness, fy), math.hypot(fy, fx) / cap


def _largest(ok: Callable[[float], bool], lo: float, hi: float, iterations: int = 40) -> float:
    """The largest value in [lo, hi] for which ``ok`` holds (``ok(lo)`` assumed), by
    bisection."""
    if ok(hi):
        return hi
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo
