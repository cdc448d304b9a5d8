"""Live telemetry: the seed's 28 statistics plus carctl's own columns, and the CSV log.

One :class:`~carctl.telemetry.stats.TelemetryStats` turns the runtime's 50 ms
:class:`~carctl.telemetry.frame.TelemetryFrame` into one
:class:`~carctl.telemetry.stats.TelemetryRow`; the HUD and the CSV file both take that row,
so what the driver sees and what the report plots are the same numbers.
"""

from carctl.telemetry.columns import COLUMNS, EXTRA_COLUMNS, SEED_COLUMNS
from carctl.telemetry.csvlog import CsvLog, CsvLogStatus
from carctl.telemetry.frame import TelemetryFrame
from carctl.telemetry.stats import TelemetryRow, TelemetryStats

__all__ = [
    "COLUMNS",
    "EXTRA_COLUMNS",
    "SEED_COLUMNS",
    "CsvLog",
    "CsvLogStatus",
    "TelemetryFrame",
    "TelemetryRow",
    "TelemetryStats",
]
