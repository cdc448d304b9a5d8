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
    """The simulated car's dynamics, stepped by the simulator at ``physics_dt``."""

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

    def reset(self, x: float, y: float, yaw: float) -> None:
        self.state = VehicleState(x=x, y=y, yaw=yaw)
        self._pending.clear()
        self._drive = MotorDemand("brake", 0.0)
        self._servo = self.car.servo_center

    def command(self, cmd: MotorCommand) -> None:
        """Queue carctl's command (motor and servo); it acts after the actuation delay."""
        drive = (
            MotorDemand("rpm", cmd.erpm)
            if cmd.erpm is not None
            else MotorDemand("brake", cmd.brake_current or 0.0)
        )
        self._pending.append((self.time + self.sim.actuation_delay, drive, cmd.servo))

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

    def _longitudinal_demand(self, vx: float) -> float:
        """Acceleration the drivetrain asks of the tyres (before the friction limit)."""
        sim, car, d = self.sim, self.car, self._drive
        if d.mode == "rpm":
            target = car.erpm_to_speed(max(-car.max_erpm, min(car.max_erpm, d.value)))
            a = sim.speed_loop_gain * (target - vx)
            brake_max = car.max_brake_current * sim.brake_decel_per_amp
            return max(-brake_max, min(sim.motor_accel_max, a))
        if d.mode == "current":  # motor torque: same amperes-to-force constant as braking
            a = d.value * sim.brake_decel_per_amp
            return max(-sim.motor_accel_max, min(sim.motor_accel_max, a))
        decel = max(0.0, d.value) * sim.brake_decel_per_amp if d.mode == "brake" else 0.0
        if abs(vx) < 1e-3:
            return -vx / max(sim.physics_dt, 1e-6)
        return -math.copysign(min(decel, abs(vx) / sim.physics_dt), vx)

    def step(self, dt: float) -> None:
        """Advance by ``dt`` seconds (semi-implicit Euler)."""
        self.time += dt
        while self._pending and self._pending[0][0] <= self.time + 1e-12:
            _, drive, servo = self._pending.popleft()
            if drive is not None:
                self._drive = drive
            if servo is not None:
                self._servo = servo
        s, car, sim, mu = self.state, self.car, self.sim, self.mu
        m = car.mass
        # Steering servo: rate-limited toward the commanded angle.
        target_delta = car.servo_to_steering(self._servo)
        max_step = sim.servo_rate * dt
        s.steering += max(-max_step, min(max_step, target_delta - s.steering))
        delta = s.steering

        a_dem = self._longitudinal_demand(s.vx)
        # Longitudinal load transfer from the last step's acceleration.
        shift = m * s.ax * sim.tyres.cg_height / car.wheelbase
        fz_f = max(0.05 * self._fz_f, self._fz_f - shift)
        fz_r = max(0.05 * self._fz_r, self._fz_r + shift)
        # 4WD: drive force split by axle load, each capped by its friction circle.
        fx_f = a_dem * m * fz_f / (fz_f + fz_r)
        fx_r = a_dem * m * fz_r / (fz_f + fz_r)
        cap_f, cap_r = mu * fz_f, mu * sim.tyres.rear_grip * fz_r
        fx_f = max(-cap_f, min(cap_f, fx_f))
        fx_r = max(-cap_r, min(cap_r, fx_r))
        resist = sim.rolling_resistance * math.tanh(s.vx / 0.05) + sim.drag * s.vx * abs(s.vx)

        vx_abs = abs(s.vx)
        blend_lo = sim.tyres.kinematic_below
        # Blend on the total speed: a car sliding sideways is not slow.
        w = min(1.0, max(0.0, (math.hypot(s.vx, s.vy) - blend_lo) / blend_lo))
        sliding = False
        if w > 0.0:
            lf, lr = self._lf, self._lr
            vxs = max(vx_abs, 0.1)
            alpha_f = delta - math.atan2(s.vy + lf * s.yaw_rate, vxs)
            alpha_r = -math.atan2(s.vy - lr * s.yaw_rate, vxs)
            fy_f, sat_f = _lateral_force(
                sim.tyres.cornering_stiffness_front * fz_f, alpha_f, cap_f, fx_f
            )
            fy_r, sat_r = _lateral_force(
                sim.tyres.cornering_stiffness_rear * fz_r, alpha_r, cap_r, fx_r
            )
            sliding = sat_f or sat_r
            cd, sd = math.cos(delta), math.sin(delta)
            ax = (fx_f * cd - fy_f * sd + fx_r) / m - resist + s.vy * s.yaw_rate
            ay = (fx_f * sd + fy_f * cd + fy_r) / m - s.vx * s.yaw_rate
            r_dot = (lf * (fx_f * sd + fy_f * cd) - lr * fy_r) / sim.tyres.yaw_inertia
            vy_dyn = s.vy + ay * dt
            r_dyn = s.yaw_rate + r_dot * dt
        else:
            ax = (fx_f + fx_r) / m - resist
            vy_dyn = r_dyn = 0.0
        vx_new = s.vx + ax * dt
        if s.vx != 0.0 and vx_new * s.vx < 0.0 and self._drive.mode in ("brake", "coast"):
            vx_new = 0.0  # brakes stop the car, they do not reverse it
        # Kinematic bicycle: no slip, yaw rate from geometry.
        beta = math.atan(self._lr * math.tan(delta) / car.wheelbase)
        r_kin = vx_new * math.cos(beta) * math.tan(delta) / car.wheelbase
        vy_kin = vx_new * math.tan(beta)
        s.vy = w * vy_dyn + (1.0 - w) * vy_kin
        s.yaw_rate = w * r_dyn + (1.0 - w) * r_kin
        s.ax = (vx_new - s.vx) / dt
        s.vx = vx_new
        s.sliding = sliding
        c, sn = math.cos(s.yaw), math.sin(s.yaw)
        s.x += (s.vx * c - s.vy * sn) * dt
        s.y += (s.vx * sn + s.vy * c) * dt
        s.yaw = (s.yaw + s.yaw_rate * dt + math.pi) % (2.0 * math.pi) - math.pi


def _lateral_force(stiffness: float, alpha: float, cap: float, fx: float) -> tuple[float, bool]:
    """Tyre lateral force: linear in slip until close to what the friction circle leaves
    after the longitudinal force, then flat (sliding); also whether the tyre slides.

    A super-ellipse knee (exponent 8) keeps the force near-linear up to ~85 % of the limit,
    like a real tyre's short transition between grip and slide, and is smooth for the
    integrator.
    """
    available = math.sqrt(max(cap * cap - fx * fx, (0.05 * cap) ** 2))
    x = stiffness * alpha / available
    force = available * x / (1.0 + x**8) ** 0.125
    return force, abs(x) > 1.2
