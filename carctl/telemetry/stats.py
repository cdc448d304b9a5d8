"""The seed's telemetry statistics (its ``log_stats`` node), computed live per sample.

Each :meth:`TelemetryStats.update` costs O(1): running sums for the whole-run averages,
:mod:`carctl.telemetry.windows` for the ``length`` and ``smooth`` windows. Definitions
follow the seed's report (docs/recording.md#telemetry-csv):

- Time is seconds since the first frame, TimeDelta the gap to the previous one; every
  ``…Delta`` is the change since the previous sample (0 for the first).
- Speed is the commanded speed; Acceleration = SpeedDelta / TimeDelta. It is undefined
  for the first sample (reported as 0) and for a sample with no time step (the previous
  value is held); such samples do not enter the acceleration minima, maxima and windows,
  so a run at constant acceleration a reports AccelerationMin = AccelerationMax = a (and
  AccelerationDelta is 0 until there are two defined accelerations).
- DistanceDelta = |Speed| × TimeDelta, Distance its sum.
- ``…Average`` is over the whole run; ``…Time`` over the last ``length`` samples;
  AccelerationSmooth over the last ``smooth`` samples (windows include the current one).
- Angle is the steering angle in degrees, Turn the steering as a fraction of the car's
  steering limit in -1..1 (the seed's Turn was its raw steering command in the same range).
- RPM = Speed × ``rpm_per_mps``: the seed derived it from the speed and a constant
  (its logs used 1299.2, an old gear ratio); carctl uses its ERPM gain. The motor's
  reported ERPM is the separate Erpm column.

Seed bug, fixed here: the seed wrote the window *maximum* into AccelerationMinTime and
the window *minimum* into AccelerationMaxTime (its ``.dat`` files show MinTime > MaxTime).
Here AccelerationMinTime is the minimum and AccelerationMaxTime the maximum of the window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from carctl.config import Config
from carctl.telemetry.columns import COLUMNS
from carctl.telemetry.frame import TelemetryFrame
from carctl.telemetry.windows import WindowExtreme, WindowMean

Cell = float | int | str | None


@dataclass(frozen=True, slots=True)
class TelemetryRow:
    """One row of telemetry: the seed's 28 columns, then carctl's, in :data:`COLUMNS` order."""

    datapoint: int
    average_time: int
    average_smooth: int
    time: float
    time_delta: float
    speed: float
    speed_delta: float
    speed_average: float
    speed_average_time: float
    speed_max: float
    speed_max_time: float
    maxspeed: float
    maxspeed_delta: float
    maxspeed_average: float
    angle: float
    angle_delta: float
    acceleration: float
    acceleration_smooth: float
    acceleration_delta: float
    acceleration_min: float
    acceleration_max: float
    acceleration_min_time: float
    acceleration_max_time: float
    distance: float
    distance_delta: float
    turn: float
    turn_delta: float
    rpm: float
    drive_mode: str
    safety: str
    v_in: float | None
    erpm: float
    speed_measured: float | None
    lap: int
    lap_time: float | None
    sim_x: float | None
    sim_y: float | None
    sim_heading: float | None
    sim_speed: float | None

    def cells(self) -> tuple[Cell, ...]:
        """The values in column order (what the CSV writes)."""
        return tuple(getattr(self, name) for name in _FIELD_NAMES)

    def as_dict(self) -> dict[str, Cell]:
        """Column name → value, in column order (what the HUD sends)."""
        return dict(zip(COLUMNS, self.cells(), strict=True))


_FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in fields(TelemetryRow))
if len(_FIELD_NAMES) != len(COLUMNS):  # pragma: no cover - a programming error at import
    raise RuntimeError("TelemetryRow fields and COLUMNS disagree")


class TelemetryStats:
    """Turns successive frames of one run into rows; make a new one for each run."""

    def __init__(
        self,
        *,
        length: int = 100,
        smooth: int = 10,
        max_steering_angle: float = math.radians(30.0),
        rpm_per_mps: float = 3465.0,
    ) -> None:
        if length < 1 or smooth < 1:
            raise ValueError(f"length and smooth must be >= 1 (got {length}, {smooth})")
        if max_steering_angle <= 0:
            raise ValueError("max_steering_angle must be positive")
        self.length = length
        self.smooth = smooth
        self._max_steering = max_steering_angle
        self._rpm_per_mps = rpm_per_mps
        self._speed_window = WindowMean(length)
        self._speed_window_max = WindowExtreme(length)
        self._accel_smooth = WindowMean(smooth)
        self._accel_window_min = WindowExtreme(length, minimum=True)
        self._accel_window_max = WindowExtreme(length)
        self._last: TelemetryRow | None = None
        self._count = 0
        self._accel_count = 0
        self._t0 = 0.0
        self._speed_sum = 0.0
        self._maxspeed_sum = 0.0

    @classmethod
    def for_config(cls, config: Config) -> TelemetryStats:
        """Windows from ``[telemetry]``, steering limit and RPM factor from ``[car]``."""
        return cls(
            length=config.telemetry.length,
            smooth=config.telemetry.smooth,
            max_steering_angle=config.car.max_steering_angle,
            rpm_per_mps=config.car.speed_to_erpm_gain,
        )

    @property
    def last(self) -> TelemetryRow | None:
        """The newest row (for a HUD that polls instead of being pushed to)."""
        return self._last

    def update(self, frame: TelemetryFrame) -> TelemetryRow:
        """Add one frame and return its row."""
        prev = self._last
        if prev is None:
            self._t0 = frame.time
        self._count += 1
        n = self._count
        time = frame.time - self._t0
        speed = float(frame.speed)
        max_speed = float(frame.max_speed)
        angle = math.degrees(frame.steering)
        turn = max(-1.0, min(1.0, frame.steering / self._max_steering))
        self._speed_sum += speed
        self._maxspeed_sum += max_speed
        if prev is None:
            dt = speed_delta = maxspeed_delta = angle_delta = turn_delta = 0.0
            distance = 0.0
            speed_max = speed
        else:
            dt = time - prev.time
            speed_delta = speed - prev.speed
            maxspeed_delta = max_speed - prev.maxspeed
            angle_delta = angle - prev.angle
            turn_delta = turn - prev.turn
            speed_max = max(prev.speed_max, speed)
            distance = prev.distance
        if prev is not None and dt > 0:
            accel = speed_delta / dt
            accel_delta = accel - prev.acceleration if self._accel_count else 0.0
            accel_stats = (
                self._accel_smooth.push(accel),
                accel if self._accel_count == 0 else min(prev.acceleration_min, accel),
                accel if self._accel_count == 0 else max(prev.acceleration_max, accel),
                self._accel_window_min.push(accel),
                self._accel_window_max.push(accel),
            )
            self._accel_count += 1
        elif prev is not None:
            accel, accel_delta = prev.acceleration, 0.0
            accel_stats = (
                prev.acceleration_smooth,
                prev.acceleration_min,
                prev.acceleration_max,
                prev.acceleration_min_time,
                prev.acceleration_max_time,
            )
        else:
            accel = accel_delta = 0.0
            accel_stats = (0.0, 0.0, 0.0, 0.0, 0.0)
        accel_smooth, accel_min, accel_max, accel_min_time, accel_max_time = accel_stats
        distance_delta = abs(speed) * max(dt, 0.0)
        row = TelemetryRow(
            datapoint=n - 1,
            average_time=self.length,
            average_smooth=self.smooth,
            time=time,
            time_delta=dt,
            speed=speed,
            speed_delta=speed_delta,
            speed_average=self._speed_sum / n,
            speed_average_time=self._speed_window.push(speed),
            speed_max=speed_max,
            speed_max_time=self._speed_window_max.push(speed),
            maxspeed=max_speed,
            maxspeed_delta=maxspeed_delta,
            maxspeed_average=self._maxspeed_sum / n,
            angle=angle,
            angle_delta=angle_delta,
            acceleration=accel,
            acceleration_smooth=accel_smooth,
            acceleration_delta=accel_delta,
            acceleration_min=accel_min,
            acceleration_max=accel_max,
            acceleration_min_time=accel_min_time,
            acceleration_max_time=accel_max_time,
            distance=distance + distance_delta,
            distance_delta=distance_delta,
            turn=turn,
            turn_delta=turn_delta,
            rpm=speed * self._rpm_per_mps,
            drive_mode=frame.drive_mode,
            safety=frame.safety,
            v_in=frame.v_in,
            erpm=float(frame.erpm),
            speed_measured=frame.speed_measured,
            lap=frame.lap,
            lap_time=frame.lap_time,
            sim_x=frame.sim_x,
            sim_y=frame.sim_y,
            sim_heading=frame.sim_heading,
            sim_speed=frame.sim_speed,
        )
        self._last = row
        return row
