"""Single-track (bicycle) vehicle model with saturating tyres.

Inputs are exactly what the VESC receives (ERPM or brake current, servo position), so the
same commands drive the simulated and the real car. Each axle's tyre force is limited by a
friction circle of radius mu * Fz shared between driving/braking and cornering: a demand
beyond it saturates the force and the car slides (understeer when the front saturates
first, oversteer when the rear does) instead of following the path. Below walking pace the
model blends into the kinematic bicycle, where slip angles are meaningless.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from carctl.config import CarConfig, SimConfig
from carctl.messages import MotorCommand, MotorDemand

G = 9.81


@dataclass
class VehicleState:
    """Pose of the centre of mass and body-frame velocities."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    yaw_rate: float = 0.0
    steering: float = 0.0  # rad, actual front wheel angle
    sliding: bool = False
    ax: float = 0.0  # m/s^2, longitudinal acceleration in the last step

    @property
    def speed(self) -> float:
        return math.copysign(math.hypot(self.vx, self.vy), self.vx)


class Vehicle:
    """The simulated car's dynamics, stepped by the simulator at ``physics_dt``.

    :meth:`advance` runs many sub-steps in one call with the state in local floats: the
    model's constants are read once per call, not once per 2 ms step, and what depends only
    on the demand (its target speed) or the wheel angle (the kinematic slip angle) is
    computed when that changes. Every sub-step does the same floating-point operations in
    the same order as a plain step would, so the trajectory is the same to the bit.
    """

    def __init__(self, car: CarConfig, sim: SimConfig, mu: float | None = None) -> None:
        self.car = car
        self.sim = sim
        self.mu = sim.mu if mu is None else mu
        self.state = VehicleState()
        self._lf = car.cg_to_front_axle
        self._lr = car.wheelbase - car.cg_to_front_axle
        self._fz_f = car.mass * G * self._lr / car.wheelbase
        self._fz_r = car.mass * G * self._lf / car.wheelbase
        self._pending: deque[tuple[float, MotorDemand | None, float | None]] = deque()
        self._drive = MotorDemand("brake", 0.0)
        self._servo = car.servo_center
        self.time = 0.0
        self._k = _Constants.of(car, sim, self._lf, self._lr, self._fz_f, self._fz_r)

    def reset(self, x: float, y: float, yaw: float) -> None:
        self.state = VehicleState(x=x, y=y, yaw=yaw)
        self._pending.clear()
        self._drive = MotorDemand("brake", 0.0)
        self._servo = self.car.servo_center

    def command(self, cmd: MotorCommand, issued: float | None = None) -> None:
        """Queue carctl's command (motor and servo); it acts after the actuation delay.
        ``issued``: when it was sent, if not now (a replay starting mid-drive, which has
        commands in flight)."""
        drive = (
            MotorDemand("rpm", cmd.erpm)
            if cmd.erpm is not None
            else MotorDemand("brake", cmd.brake_current or 0.0)
        )
        sent = self.time if issued is None else issued
        self._pending.append((sent + self.sim.actuation_delay, drive, cmd.servo))

    def set_drive(self, drive: MotorDemand) -> None:
        """Queue a motor demand alone, as a VESC receives it from any controller."""
        self._pending.append((self.time + self.sim.actuation_delay, drive, None))

    def set_servo(self, position: float) -> None:
        """Queue a servo position alone (0..1)."""
        self._pending.append((self.time + self.sim.actuation_delay, None, position))

    @property
    def drive(self) -> MotorDemand:
        return self._drive

    @property
    def servo(self) -> float:
        return self._servo

    def step(self, dt: float) -> None:
        """Advance by ``dt`` seconds (one semi-implicit Euler step)."""
        self.advance(1, dt)

    def advance(self, n: int, dt: float) -> None:
        """Advance by ``n`` semi-implicit Euler steps of ``dt`` seconds each."""
        k, mu, pending = self._k, self.mu, self._pending
        s = self.state
        x, y, yaw, vx, vy, r = s.x, s.y, s.yaw, s.vx, s.vy, s.yaw_rate
        steering, sliding, ax_last = s.steering, s.sliding, s.ax
        t = self.time
        demand = _Demand.of(self._drive, k)
        target_delta = self.car.servo_to_steering(self._servo)
        servo_rate = k.servo_rate
        cap_r_share = mu * k.rear_grip
        kin_delta = math.nan  # the wheel angle the kinematic terms below were computed for
        tan_d = cos_beta = vy_share = cd = sd = 0.0
        wheelbase, lf, lr, m = k.wheelbase, k.lf, k.lr, k.mass
        sub = 0
        t_end = t + dt
        h = dt
        while sub < n:
            # A command acts from the moment it falls due: a sub-step it falls due inside
            # is cut there (so the delay is exact, not rounded to a sub-step).
            if pending and pending[0][0] < t_end - 1e-12:
                if pending[0][0] <= t + 1e-12:
                    while pending and pending[0][0] <= t + 1e-12:
                        _, drive, servo = pending.popleft()
                        if drive is not None:
                            self._drive = drive
                        if servo is not None:
                            self._servo = servo
                    demand = _Demand.of(self._drive, k)
                    target_delta = self.car.servo_to_steering(self._servo)
                    continue
                stop = pending[0][0]
                h = stop - t
            else:
                stop = t_end
            max_step = servo_rate * h
            # Steering servo: rate-limited toward the commanded angle.
            # The builtins' min/max written out, with their exact semantics (min(a, b) is
            # b if b < a else a): a call each costs more than the arithmetic here.
            gap = target_delta - steering
            gap = gap if gap < max_step else max_step
            steering += gap if gap > -max_step else -max_step
            delta = steering

            a_dem = demand.acceleration(vx, k)
            # Longitudinal load transfer from the last step's acceleration.
            shift = m * ax_last * k.cg_height / wheelbase
            fz_f = k.fz_f - shift
            fz_f = fz_f if fz_f > k.fz_f_floor else k.fz_f_floor
            fz_r = k.fz_r + shift
            fz_r = fz_r if fz_r > k.fz_r_floor else k.fz_r_floor
            # 4WD: drive force split by axle load, each capped by its friction circle.
            fx_f = a_dem * m * fz_f / (fz_f + fz_r)
            fx_r = a_dem * m * fz_r / (fz_f + fz_r)
            cap_f, cap_r = mu * fz_f, cap_r_share * fz_r
            fx_f = fx_f if fx_f < cap_f else cap_f
            fx_f = fx_f if fx_f > -cap_f else -cap_f
            fx_r = fx_r if fx_r < cap_r else cap_r
            fx_r = fx_r if fx_r > -cap_r else -cap_r
            resist = k.rolling_resistance * math.tanh(vx / 0.05) + k.drag * vx * abs(vx)

            vx_abs = abs(vx)
            # Blend on the total speed: a car sliding sideways is not slow.
            w = (math.hypot(vx, vy) - k.blend_lo) / k.blend_lo
            w = w if w > 0.0 else 0.0
            w = w if w < 1.0 else 1.0
            if delta != kin_delta:
                kin_delta = delta
                tan_d = math.tan(delta)
                beta = math.atan(lr * tan_d / wheelbase)
                cos_beta = math.cos(beta)
                vy_share = math.tan(beta)
                cd, sd = math.cos(delta), math.sin(delta)
            sliding = False
            if w > 0.0:
                vxs = 0.1 if vx_abs < 0.1 else vx_abs
                alpha_f = delta - math.atan2(vy + lf * r, vxs)
                alpha_r = -math.atan2(vy - lr * r, vxs)
                # Each tyre's lateral force: linear in slip until close to what the friction
                # circle leaves after the longitudinal force, then flat (sliding). A
                # super-ellipse knee (exponent 8) keeps it near-linear up to ~85 % of the
                # limit, like a real tyre's short transition between grip and slide, and is
                # smooth for the integrator. Written out per axle (a call per axle and step
                # costs more than its arithmetic); max(a, b) as b if b > a else a.
                avail = cap_f * cap_f - fx_f * fx_f
                least = (0.05 * cap_f) ** 2
                avail = math.sqrt(least if least > avail else avail)
                xf = k.stiffness_front * fz_f * alpha_f / avail
                fy_f = avail * xf / (1.0 + xf**8) ** 0.125
                avail = cap_r * cap_r - fx_r * fx_r
                least = (0.05 * cap_r) ** 2
                avail = math.sqrt(least if least > avail else avail)
                xr = k.stiffness_rear * fz_r * alpha_r / avail
                fy_r = avail * xr / (1.0 + xr**8) ** 0.125
                sliding = abs(xf) > 1.2 or abs(xr) > 1.2
                ax = (fx_f * cd - fy_f * sd + fx_r) / m - resist + vy * r
                ay = (fx_f * sd + fy_f * cd + fy_r) / m - vx * r
                r_dot = (lf * (fx_f * sd + fy_f * cd) - lr * fy_r) / k.yaw_inertia
                vy_dyn = vy + ay * h
                r_dyn = r + r_dot * h
            else:
                ax = (fx_f + fx_r) / m - resist
                vy_dyn = r_dyn = 0.0
            vx_new = vx + ax * h
            if vx != 0.0 and vx_new * vx < 0.0 and demand.stops:
                vx_new = 0.0  # brakes stop the car, they do not reverse it
            # Kinematic bicycle: no slip, yaw rate from geometry.
            r_kin = vx_new * cos_beta * tan_d / wheelbase
            vy_kin = vx_new * vy_share
            vy = w * vy_dyn + (1.0 - w) * vy_kin
            r = w * r_dyn + (1.0 - w) * r_kin
            ax_last = (vx_new - vx) / h
            vx = vx_new
            c, sn = math.cos(yaw), math.sin(yaw)
            x += (vx * c - vy * sn) * h
            y += (vx * sn + vy * c) * h
            yaw = (yaw + r * h + math.pi) % (2.0 * math.pi) - math.pi
            if stop == t_end:
                t = t_end
                sub += 1
                t_end = t + dt
                h = dt
            else:
                t = stop
                h = t_end - t
        self.time = t
        s.x, s.y, s.yaw, s.vx, s.vy, s.yaw_rate = x, y, yaw, vx, vy, r
        s.steering, s.sliding, s.ax = steering, sliding, ax_last


@dataclass(frozen=True)
class _Constants:
    """What one sub-step reads of the car and the simulator, as plain floats."""

    mass: float
    wheelbase: float
    lf: float
    lr: float
    fz_f: float
    fz_r: float
    fz_f_floor: float
    fz_r_floor: float
    cg_height: float
    rear_grip: float
    stiffness_front: float
    stiffness_rear: float
    yaw_inertia: float
    blend_lo: float
    servo_rate: float
    rolling_resistance: float
    drag: float
    speed_loop_gain: float
    motor_accel_max: float
    brake_max: float
    brake_decel_per_amp: float
    max_erpm: float
    speed_to_erpm_gain: float
    physics_dt: float

    @classmethod
    def of(
        cls, car: CarConfig, sim: SimConfig, lf: float, lr: float, fz_f: float, fz_r: float
    ) -> _Constants:
        t = sim.tyres
        return cls(
            mass=car.mass,
            wheelbase=car.wheelbase,
            lf=lf,
            lr=lr,
            fz_f=fz_f,
            fz_r=fz_r,
            fz_f_floor=0.05 * fz_f,
            fz_r_floor=0.05 * fz_r,
            cg_height=t.cg_height,
            rear_grip=t.rear_grip,
            stiffness_front=t.cornering_stiffness_front,
            stiffness_rear=t.cornering_stiffness_rear,
            yaw_inertia=t.yaw_inertia,
            blend_lo=t.kinematic_below,
            servo_rate=sim.servo_rate,
            rolling_resistance=sim.rolling_resistance,
            drag=sim.drag,
            speed_loop_gain=sim.speed_loop_gain,
            motor_accel_max=sim.motor_accel_max,
            brake_max=car.max_brake_current * sim.brake_decel_per_amp,
            brake_decel_per_amp=sim.brake_decel_per_amp,
            max_erpm=car.max_erpm,
            speed_to_erpm_gain=car.speed_to_erpm_gain,
            physics_dt=sim.physics_dt,
        )


class _Demand:
    """The drivetrain's demand reduced to what a sub-step needs: the speed loop's target
    (ERPM), a fixed acceleration (motor current), or a deceleration toward standstill
    (brake, coast)."""

    __slots__ = ("fixed", "kind", "stops", "target")

    def __init__(self, kind: int, target: float, fixed: float, stops: bool) -> None:
        self.kind, self.target, self.fixed, self.stops = kind, target, fixed, stops

    @classmethod
    def of(cls, d: MotorDemand, k: _Constants) -> _Demand:
        if d.mode == "rpm":
            erpm = max(-k.max_erpm, min(k.max_erpm, d.value))
            return cls(_SPEED_LOOP, erpm / k.speed_to_erpm_gain, 0.0, False)
        if d.mode == "current":  # motor torque: same amperes-to-force constant as braking
            a = d.value * k.brake_decel_per_amp
            return cls(_FIXED, 0.0, max(-k.motor_accel_max, min(k.motor_accel_max, a)), False)
        decel = max(0.0, d.value) * k.brake_decel_per_amp if d.mode == "brake" else 0.0
        return cls(_TO_STANDSTILL, 0.0, decel, d.mode in ("brake", "coast"))

    def acceleration(self, vx: float, k: _Constants) -> float:
        """Acceleration the drivetrain asks of the tyres (before the friction limit)."""
        if self.kind == _SPEED_LOOP:
            a = k.speed_loop_gain * (self.target - vx)
            a = a if a < k.motor_accel_max else k.motor_accel_max
            return a if a > -k.brake_max else -k.brake_max
        if self.kind == _FIXED:
            return self.fixed
        if abs(vx) < 1e-3:
            return -vx / max(k.physics_dt, 1e-6)
        return -math.copysign(min(self.fixed, abs(vx) / k.physics_dt), vx)


_SPEED_LOOP, _FIXED, _TO_STANDSTILL = 0, 1, 2
