"""Telemetry of one run: the statistics and the CSV, sampled every ``[telemetry] interval``.

The same sink serves the car, every simulator mode and tests; only what fills its frames
differs (the car's own view, plus the simulator's ground truth where there is one).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from datetime import datetime
from pathlib import Path

from carctl.clock import Clock
from carctl.config import Config
from carctl.telemetry.csvlog import CsvLog
from carctl.telemetry.frame import TelemetryFrame
from carctl.telemetry.stats import TelemetryRow, TelemetryStats


class TelemetrySink:
    """Statistics and CSV for one run, sampled every ``[telemetry] interval``."""

    def __init__(self, config: Config, path: Path | None, start: datetime) -> None:
        self.interval = config.telemetry.interval
        self.stats = TelemetryStats.for_config(config)
        self._now = 0.0
        self.log = CsvLog.for_config(config, start, path=path, clock=lambda: self._now)
        self.last: TelemetryRow | None = None
        self._next = -math.inf

    def due(self, now: float) -> bool:
        return now + 1e-9 >= self._next

    def sample(self, frame: TelemetryFrame) -> TelemetryRow:
        self._now = frame.time
        if frame.time >= self._next + self.interval:  # the first sample, or after a stall
            self._next = frame.time + self.interval
        else:
            self._next += self.interval
        row = self.stats.update(frame)
        self.log.write(row)
        self.last = row
        return row

    def close(self) -> None:
        self.log.close()


async def sample_forever(
    sink: TelemetrySink, frame: Callable[[], TelemetryFrame], clock: Clock
) -> None:
    """A row every ``sink.interval`` on ``clock`` until cancelled (real-time runs)."""
    while True:
        sink.sample(frame())
        await clock.sleep(sink.interval)
