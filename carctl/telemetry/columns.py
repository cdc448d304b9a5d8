"""Column names and order of a telemetry row, shared by the statistics, the CSV and reports.

The first 28 are the seed's (docs/recording.md#telemetry-csv) with the seed's names;
units: Angle in degrees, Turn in -1..1, speeds in m/s, Distance in m, times in s. The seed's
``.dat`` files spell the same names in lower case, so readers match names case-insensitively.
"""

from __future__ import annotations

from typing import Final

SEED_COLUMNS: Final[tuple[str, ...]] = (
    "Datapoint",
    "AverageTime",
    "AverageSmooth",
    "Time",
    "TimeDelta",
    "Speed",
    "SpeedDelta",
    "SpeedAverage",
    "SpeedAverageTime",
    "SpeedMax",
    "SpeedMaxTime",
    "Maxspeed",
    "MaxspeedDelta",
    "MaxspeedAverage",
    "Angle",
    "AngleDelta",
    "Acceleration",
    "AccelerationSmooth",
    "AccelerationDelta",
    "AccelerationMin",
    "AccelerationMax",
    "AccelerationMinTime",
    "AccelerationMaxTime",
    "Distance",
    "DistanceDelta",
    "Turn",
    "TurnDelta",
    "RPM",
)

EXTRA_COLUMNS: Final[tuple[str, ...]] = (
    "DriveMode",
    "Safety",
    "VIn",
    "Erpm",
    "SpeedMeasured",
    "Lap",
    "LapTime",
    "SimX",
    "SimY",
    "SimHeading",
    "SimSpeed",
)

COLUMNS: Final[tuple[str, ...]] = SEED_COLUMNS + EXTRA_COLUMNS

# Columns that hold text, not numbers (readers keep them as strings).
TEXT_COLUMNS: Final[frozenset[str]] = frozenset({"DriveMode", "Safety"})
