"""What is fitted, and the simulator's rollout over one segment.

The model is the simulator's own vehicle (:class:`carctl.sim.vehicle.Vehicle`): the fit
adjusts its constants until, driven by the recorded commands, it moves like the recorded
car. The rollout steps it between the recorded scan and tick times the way the fast
simulator steps its world (the same sub-steps of ``physics_dt``), so on a simulated
recording the model's structure is exactly the recorded car's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from carctl.config import CarConfig, SimConfig
from carctl.messages import FloatArray, MotorCommand
from carctl.sim.vehicle import Vehicle, VehicleState
from carctl.sysid.motion import Segment


@dataclass(frozen=True)
class Param:
    """One fitted constant: where it lives in the configuration and how it is scaled."""

    name: str  # the configuration key
    section: str  # "car", "sim" or "sim.tyres"
    label: str
    unit: str
    scale: float  # its typical size: the optimiser works on value / scale
    lo: float
    hi: float

    @property
    def key(self) -> str:
        return f"{self.section}.{self.name}"


PARAMS: tuple[Param, ...] = (
    Param("mu", "sim", "front friction μ", "", 1.0, 0.05, 2.0),
    Param("rear_grip", "sim.tyres", "rear/front friction ratio", "", 1.0, 0.5, 2.0),
    Param(
        "cornering_stiffness_front",
        "sim.tyres",
        "front cornering stiffness",
        "1/rad",
        5.0,
        0.3,
        40.0,
    ),
    Param(
        "cornering_stiffness_rear", "sim.tyres", "rear cornering stiffness", "1/rad", 5.0, 0.3, 40.0
    ),
    Param("motor_accel_max", "sim", "motor acceleration", "m/s²", 7.0, 0.3, 50.0),
    Param("drag", "sim", "aerodynamic drag", "1/m", 0.02, 0.0, 1.0),
    Param("rolling_resistance", "sim", "rolling resistance", "m/s²", 0.2, 0.0, 5.0),
    Param("brake_decel_per_amp", "sim", "brake deceleration per amp", "m/s²/A", 0.5, 0.005, 5.0),
    Param("speed_loop_gain", "sim", "VESC speed loop gain", "1/s", 12.0, 0.5, 200.0),
    Param("servo_rate", "sim", "servo rate", "rad/s", 6.0, 0.3, 100.0),
    Param("speed_to_erpm_gain", "car", "ERPM per m/s", "ERPM/(m/s)", 3465.0, 50.0, 100000.0),
    Param("servo_center", "car", "servo position for straight", "", 0.02, 0.0, 1.0),
    Param("actuation_delay", "sim", "actuation delay", "s", 0.02, 0.0, 0.3),
)
"""The constants fitted, with the bounds they are held in."""


def current_values(car: CarConfig, sim: SimConfig) -> dict[str, float]:
    """The configured value of every fitted constant."""
    out: dict[str, float] = {}
    for p in PARAMS:
        section: Any = car if p.section == "car" else sim.tyres if p.section == "sim.tyres" else sim
        out[p.name] = float(getattr(section, p.name))
    return out


def configs(
    car: CarConfig, sim: SimConfig, values: dict[str, float]
) -> tuple[CarConfig, SimConfig]:
    """``car`` and ``sim`` with ``values`` in place (no validation: the bounds hold them)."""
    by_section: dict[str, dict[str, float]] = {"car": {}, "sim": {}, "sim.tyres": {}}
    for p in PARAMS:
        if p.name in values:
            by_section[p.section][p.name] = values[p.name]
    tyres = sim.tyres.model_copy(update=by_section["sim.tyres"])
    new_sim = sim.model_copy(update={**by_section["sim"], "tyres": tyres})
    return car.model_copy(update=by_section["car"]), new_sim


@dataclass(frozen=True)
class Rollout:
    """The model's LiDAR poses at the segment's scans (relative to the first) and the
    ERPM its VESC would report at the recorded wheel-speed times."""

    lidar: FloatArray  # (n, 3)
    erpm: FloatArray
    speed_t: FloatArray  # event times
    speed: FloatArray  # the model's forward speed at each event
    yaw_rate: FloatArray
    use: FloatArray  # (events, 2): front and rear tyres' lateral demand over what is left


def _command(seg: Segment, k: int) -> MotorCommand:
    erpm = float(seg.cmd_erpm[k])
    servo = float(seg.cmd_servo[k])
    if math.isnan(erpm):
        return MotorCommand(servo=servo, brake_current=float(seg.cmd_brake[k]))
    return MotorCommand(servo=servo, erpm=erpm)


def rollout(
    seg: Segment,
    car: CarConfig,
    sim: SimConfig,
    start: tuple[float, float, float],
    mount_x: float,
) -> Rollout:
    """Drive the model through ``seg`` from ``start`` = (vx, vy, yaw rate) at its first
    scan, with the commands recorded (those issued before it still in flight).

    It is stepped as the fast simulator steps its world: from each recorded scan or tick
    to the next in sub-steps of about ``physics_dt``, each command queued at its tick and
    acting ``actuation_delay`` later. The vehicle cuts a sub-step where a command falls
    due, so the delay is exact and a continuous unknown (a derivative exists), and on a
    simulated recording the model does what the simulator did."""
    delay = sim.actuation_delay
    v = Vehicle(car, sim)
    t0 = seg.t0
    effect = seg.cmd_t + delay
    active = int(np.searchsorted(effect, t0 + 1e-9))  # commands acting from the start
    v.time = t0
    v.state = VehicleState(
        x=-mount_x,
        y=0.0,
        yaw=0.0,
        vx=start[0],
        vy=start[1],
        yaw_rate=start[2],
        steering=wheel_angle(seg, car, sim.servo_rate, effect, active, t0),
    )
    if active > 0:
        v.command(_command(seg, active - 1), issued=t0 - delay)  # acting already
    events = seg.events
    n_ev = len(events)
    speed = np.empty(n_ev)
    yaw_rate = np.empty(n_ev)
    motion = np.empty((n_ev, 3))  # sideways speed, wheel angle, forward acceleration
    poses = np.empty((len(seg.scan_t), 3))
    scan_i = 0
    k = active
    dt_phys = sim.physics_dt
    n_cmd = len(effect)
    cmd_t = seg.cmd_t
    scan_t = seg.scan_t
    for e in range(n_ev):
        now = float(events[e])
        while k < n_cmd and cmd_t[k] <= now + 1e-9:
            v.command(_command(seg, k), issued=float(cmd_t[k]))
            k += 1
        s = v.state
        speed[e] = s.vx
        yaw_rate[e] = s.yaw_rate
        motion[e] = (s.vy, s.steering, s.ax)
        if scan_i < len(poses) and abs(scan_t[scan_i] - now) < 1e-6:
            poses[scan_i] = (
                s.x + mount_x * math.cos(s.yaw),
                s.y + mount_x * math.sin(s.yaw),
                s.yaw,
            )
            scan_i += 1
        if e + 1 < n_ev:
            dt = float(events[e + 1]) - now
            n = max(1, round(dt / dt_phys))
            v.advance(n, dt / n)
            v.time = float(events[e + 1])
    erpm = np.interp(seg.vesc_t, events, speed) * car.speed_to_erpm_gain
    use = tyre_use(car, sim, speed, yaw_rate, motion)
    return Rollout(poses[:scan_i], erpm, events, speed, yaw_rate, use)


def tyre_use(
    car: CarConfig, sim: SimConfig, vx: FloatArray, r: FloatArray, motion: FloatArray
) -> FloatArray:
    """How near each axle's tyres were to sliding: the lateral force their slip asks
    (linear in the slip angle) over what the friction circle leaves after the
    longitudinal force, as the vehicle computes it (1 is the limit; the force is flat
    beyond). Zero below the speed where the model is kinematic. The longitudinal force
    is taken from the car's acceleration (the drive's demand is not kept): near enough to
    tell a tyre at its limit from one far below it."""
    vy, delta, ax = motion[:, 0], motion[:, 1], motion[:, 2]
    t = sim.tyres
    lf = car.cg_to_front_axle
    lr = car.wheelbase - lf
    fz_f0 = car.mass * 9.81 * lr / car.wheelbase
    fz_r0 = car.mass * 9.81 * lf / car.wheelbase
    shift = car.mass * ax * t.cg_height / car.wheelbase
    fz_f = np.maximum(fz_f0 - shift, 0.05 * fz_f0)
    fz_r = np.maximum(fz_r0 + shift, 0.05 * fz_r0)
    fx = car.mass * ax
    vxs = np.maximum(np.abs(vx), 0.1)
    alpha_f = delta - np.arctan2(vy + lf * r, vxs)
    alpha_r = -np.arctan2(vy - lr * r, vxs)
    out = np.zeros((len(vx), 2))
    for col, (fz, alpha, cap, c) in enumerate(
        (
            (fz_f, alpha_f, sim.mu * fz_f, t.cornering_stiffness_front),
            (fz_r, alpha_r, sim.mu * t.rear_grip * fz_r, t.cornering_stiffness_rear),
        )
    ):
        share = fz / (fz_f + fz_r)
        avail = np.sqrt(np.maximum(cap * cap - (fx * share) ** 2, (0.05 * cap) ** 2))
        out[:, col] = np.abs(c * fz * alpha / avail)
    out[np.hypot(vx, vy) <= t.kinematic_below] = 0.0
    return out


def wheel_angle(
    seg: Segment, car: CarConfig, rate: float, effect: FloatArray, active: int, t0: float
) -> float:
    """The wheels' angle at ``t0``: the servo's slew limit run over the commands before,
    from the first one (by then long reached) on."""
    if active == 0:
        return car.servo_to_steering(float(seg.cmd_servo[0]))
    angle = car.servo_to_steering(float(seg.cmd_servo[0]))
    for k in range(active):
        until = float(effect[k + 1]) if k + 1 < active else t0
        target = car.servo_to_steering(float(seg.cmd_servo[k]))
        reach = rate * max(0.0, until - float(effect[k]))
        gap = target - angle
        angle = target if abs(gap) <= reach else angle + math.copysign(reach, gap)
    return angle
