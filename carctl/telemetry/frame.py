"""What the runtime hands to telemetry every 50 ms: raw inputs only, no statistics."""

from __future__ import annotations

import math
from dataclasses import dataclass

from carctl.messages import DriveRequest


@dataclass(frozen=True, slots=True)
class TelemetryFrame:
    """One sample of the car's state as the runtime knows it.

    ``time`` is the runtime clock's reading (s, any origin; the statistics subtract the
    first one). ``speed`` is the commanded speed (the seed's "Speed"), ``max_speed`` the
    driver's current speed limit (the seed's "Maxspeed"), ``steering`` the commanded
    steering angle in rad (positive = left), ``erpm`` the motor's electrical RPM as the VESC
    reports it. ``lap`` counts completed laps and ``lap_time`` is the duration of the last
    completed one (None before the first), so each lap's time is exact, not rounded to a
    sample. The ``sim_*`` fields are the simulator's ground truth and None on the car.
    """

    time: float
    speed: float
    max_speed: float
    steering: float
    erpm: float
    drive_mode: str = ""
    safety: str = ""
    v_in: float | None = None
    speed_measured: float | None = None
    lap: int = 0
    lap_time: float | None = None
    sim_x: float | None = None
    sim_y: float | None = None
    sim_heading: float | None = None
    sim_speed: float | None = None


def driver_limit(request: DriveRequest | None) -> float:
    """The driver's speed limit as the seed logged it ("Maxspeed")."""
    if request is None:
        return 0.0
    return request.speed_limit if math.isfinite(request.speed_limit) else request.speed
