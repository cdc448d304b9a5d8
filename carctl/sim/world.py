"""The simulated world of one car: its track, static obstacles, vehicle, LiDAR and referee.

It owns the vehicle, the LiDAR and the referee (collisions, laps). Time moves only through
``advance``, so the same world runs stepped in fast mode and paced in real time. Several
cars on one track are several worlds joined by :class:`carctl.sim.field.Field`, which
shows each car's LiDAR the others' bodies and finds their contacts.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from carctl.config import Config
from carctl.messages import FloatArray, MotorCommand, Scan
from carctl.sim.clutter import Clutter
from carctl.sim.collision import FootprintChecker
from carctl.sim.friction import MuMap
from carctl.sim.laptimer import LapEvent, LapTimer
from carctl.sim.lidar import LidarNoise, RayCaster
from carctl.sim.obstacles import Box
from carctl.sim.track import Track
from carctl.sim.vehicle import Vehicle, VehicleState


@dataclass(frozen=True)
class Crash:
    """Where and how fast a car was when it touched something. A contact with another car
    names it (``other``), says whether this car was the one that ran into it
    (``striker``) and the speed at which the two closed in on each other."""

    time: float
    x: float
    y: float
    speed: float
    other: str = ""
    striker: bool = False
    closing_speed: float = 0.0

    def describe(self) -> str:
        text = f"crash at t={self.time:.2f} s, x={self.x:.2f} y={self.y:.2f}, {self.speed:.2f} m/s"
        if self.other:
            verb = "ran into" if self.striker else "was hit by"
            text += f"; {verb} {self.other}, closing at {self.closing_speed:.2f} m/s"
        return text

    def to_json(self) -> dict[str, Any]:
        """Time, position and speed; for a contact also the other car, who struck and the
        closing speed (a crash into a wall keeps the four keys it always had)."""
        out: dict[str, Any] = {
            "time": round(self.time, 3),
            "x": round(self.x, 3),
            "y": round(self.y, 3),
            "speed": round(self.speed, 3),
        }
        if self.other:
            out.update(
                other=self.other,
                striker=self.striker,
                closing_speed=round(self.closing_speed, 3),
            )
        return out


def world_segments(track: Track, obstacles: list[Box]) -> FloatArray:
    """Every segment of a world: the track's walls, then each obstacle's four sides."""
    out: FloatArray = np.vstack([track.wall_segments, *(b.segments() for b in obstacles)])
    return out


class World:
    """Track, obstacles, car, LiDAR and referee, advanced in fixed physics steps."""

    def __init__(
        self,
        track: Track,
        config: Config,
        obstacles: list[Box] | None = None,
        mu: float | None = None,
        seed: int = 0,
        lidar: RayCaster | None = None,
    ) -> None:
        """``lidar``: a ray caster built over this world's segments (walls, then each
        obstacle's), to reuse the cells it has indexed; by default a new one, UST-10LX."""
        self.track = track
        self.config = config
        self.obstacles = list(obstacles or [])
        boxes = [b.segments() for b in self.obstacles]
        self.segments = world_segments(track, self.obstacles)
        if lidar is not None and not np.array_equal(lidar.segments, self.segments):
            raise ValueError("the ray caster was built over other segments than this world's")
        self.lidar = lidar or RayCaster(self.segments)
        self.footprint = FootprintChecker(
            track.wall_grid,
            track.wall_clearance,
            boxes,
            config.car.length / 2,
            config.car.width / 2,
        )
        self.rng = np.random.default_rng(seed)
        sim = config.sim
        self.noise = LidarNoise(self.rng, sim.lidar_noise)
        self.clutter = Clutter(
            self.rng,
            spurious=sim.lidar_spurious,
            dropout=sim.lidar_dropout,
            range_max=self.lidar.geometry.range_max,
        )
        g = self.lidar.geometry
        self._beam_angles: FloatArray = np.asarray(
            g.angle_min + g.angle_increment * np.arange(g.n_beams), dtype=np.float64
        )
        # The car as it really is: [car], with [sim.plant]'s differences (a car to identify).
        self.plant = sim.plant.car(config.car)
        self.vehicle = Vehicle(self.plant, sim, mu)
        self.mu_map = MuMap(self.vehicle.mu, sim.mu_patches) if sim.mu_patches else None
        self.timer = LapTimer(track.gates())
        self.time = 0.0
        self.distance = 0.0
        self.crash: Crash | None = None
        self.v_max = 0.0
        # The bodies of the other cars on the track (segments, four per car) at the time
        # asked; set by a :class:`carctl.sim.field.Field`, None for a car alone.
        self.others: Callable[[], FloatArray] | None = None
        pose = track.start_pose()
        self.vehicle.reset(pose.x, pose.y, pose.yaw)
        self.timer.update(pose.x, pose.y, 0.0)

    def place(self, x: float, y: float, yaw: float) -> None:
        """Start the car at rest at another pose (a car placed ahead on the grid): its lap
        timer starts there too."""
        self.vehicle.reset(x, y, yaw)
        self.timer = LapTimer(self.track.gates())
        self.timer.update(x, y, self.time)

    @property
    def state(self) -> VehicleState:
        return self.vehicle.state

    def command(self, cmd: MotorCommand) -> None:
        self.vehicle.command(cmd)

    def advance(self, dt: float) -> list[LapEvent]:
        """Step physics for ``dt`` seconds; check collisions and laps once at the end."""
        if self.crash is not None:
            return []
        v = self.vehicle
        n = max(1, round(dt / self.config.sim.physics_dt))
        h = dt / n
        x0, y0 = v.state.x, v.state.y
        if self.mu_map is not None:
            v.mu = self.mu_map.at(x0, y0, self.time)
        v.advance(n, h)
        self.time += dt
        s = v.state
        self.distance += math.hypot(s.x - x0, s.y - y0)
        self.v_max = max(self.v_max, abs(s.speed))
        if self.collides():
            self.crash = Crash(self.time, s.x, s.y, s.speed)
            return []
        event = self.timer.update(s.x, s.y, self.time)
        return [event] if event else []

    def collides(self) -> bool:
        """Whether the car's footprint touches a wall or an obstacle where it is now."""
        s = self.vehicle.state
        return self.footprint.hits(s.x, s.y, s.yaw)

    def lidar_pose(self) -> tuple[float, float, float]:
        s = self.vehicle.state
        mx = self.config.lidar.mount_x
        return s.x + mx * math.cos(s.yaw), s.y + mx * math.sin(s.yaw), s.yaw

    def scan_ranges(self) -> np.ndarray:
        """One noisy revolution in metres (``inf`` = no echo), as the sensor would measure:
        range noise, then the clutter (``lidar_spurious`` short returns, ``lidar_dropout``
        lost ones), all drawn from the world's generator."""
        pose = self.lidar_pose()
        x, y, yaw = pose
        exact = self.lidar.cast(x, y, yaw)
        if self.others is not None:
            bodies = self.others()
            if len(bodies):
                exact = np.minimum(exact, self.lidar.cast_moving(bodies, x, y, yaw))
        ranges = self.noise.apply(exact, self.lidar.geometry)
        c = self.clutter
        if c.spurious > 0.0 or c.dropout > 0.0 or c.reflective:
            ranges = c.apply(ranges, self._beam_angles, pose)
        return ranges

    def scan(self) -> Scan:
        g = self.lidar.geometry
        return Scan(
            ranges=self.scan_ranges(),
            angle_min=g.angle_min,
            angle_increment=g.angle_increment,
            stamp=self.time,
            range_min=g.range_min,
            range_max=g.range_max,
            sensor_stamp=self.time,
        )
