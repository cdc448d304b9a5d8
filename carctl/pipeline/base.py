"""The interface every driver implements, so the runtime can swap them per scan."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from carctl.messages import DriveRequest, Scan
from carctl.params import LiveParams


@dataclass(frozen=True)
class VehicleEstimate:
    """What the driver may know about the car besides the scan: its own commands and the
    VESC's wheel speed (odometry a driver may use as a prior, never as truth)."""

    speed: float  # commanded (after the acceleration ramp)
    steering: float = 0.0  # commanded
    measured_speed: float | None = None  # the VESC's wheel speed from its ERPM, if fresh


class Driver(Protocol):
    """Maps one scan to one request. Drivers keep no map; controller state (PID) is allowed."""

    name: str

    def reset(self) -> None:
        """Forget controller state, e.g. after the car was stopped."""
        ...

    def step(self, scan: Scan, params: LiveParams, state: VehicleEstimate) -> DriveRequest: ...
