"""The interface every driver implements, so the runtime can swap them per scan."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from carctl.messages import DriveRequest, Scan
from carctl.params import LiveParams


@dataclass(frozen=True)
class VehicleEstimate:
    """What the driver may know about the car besides the scan.

    ``speed`` and ``steering`` are the commands (after the acceleration ramp);
    ``measured_speed`` is the VESC's wheel speed from its ERPM (m/s), when a VESC reading
    is at hand: it over-reads when the wheels spin and under-reads when they lock.
    """

    speed: float
    steering: float = 0.0
    measured_speed: float | None = None


class Driver(Protocol):
    """Maps one scan to one request. Drivers keep no map; controller state (PID) is allowed."""

    name: str

    def reset(self) -> None:
        """Forget controller state, e.g. after the car was stopped."""
        ...

    def step(self, scan: Scan, params: LiveParams, state: VehicleEstimate) -> DriveRequest: ...
