"""What the control loop did in a tick: the drive mode, why, and what it commanded.

Lives beside the supervisor that decides the mode, below everything that reports it (the
runtime, the recorder, telemetry, the HUD and the systemd status line).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

from carctl.messages import MotorCommand


class DriveMode(StrEnum):
    """Who may move the car this tick. A ``StrEnum`` so logs, CSVs and recordings keep the
    words they always had."""

    LOCKED = "LOCKED"  # braked: no dead-man, a fault, or the latch waits for a fresh press
    MANUAL = "MANUAL"  # the gamepad drives (teleop), under the same filters
    AUTONOMOUS = "AUTONOMOUS"  # the driver's requests go to the motor
    REPLAY = "REPLAY"  # a recording is being replayed: nothing reaches a motor


@dataclass(frozen=True)
class ControlStatus:
    """The last tick's decision and command (for telemetry, the HUD and recordings)."""

    mode: DriveMode
    reason: str
    speed: float
    steering: float
    sent: bool
    braking: bool = True
    time: float = 0.0
    filters: dict[str, str] = field(default_factory=dict)  # each safety filter's state
    command: MotorCommand | None = None  # what this tick handed to the VESC
