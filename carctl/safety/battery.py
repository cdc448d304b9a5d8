"""Battery guard: v_in filtered against load sag, a warning level and a sustained cut-off.

A LiPo's terminal voltage dips by I·R under acceleration and recovers at once, so the raw
v_in would trip the cut-off on every launch. A first-order low-pass plus a sustain time
ignore those dips while still catching a pack that is really empty. Once at cut-off the
guard stays there (a pack does not recharge while driving): autonomous is refused and
teleop crawls, so the car can still be brought back by hand.
"""

from __future__ import annotations

import math

from carctl.config import SafetyConfig

FULL_CELL = 4.25  # V: a charged LiPo cell is at most this, used to count cells


def detect_cells(v_in: float) -> int:
    """Cells of a LiPo pack from its voltage at start (a 3S pack reads 9.9–12.6 V)."""
    return max(1, math.ceil(v_in / FULL_CELL))


class BatteryGuard:
    def __init__(self, config: SafetyConfig) -> None:
        self.config = config
        self.cells = config.battery_cells
        self.filtered: float | None = None
        self.cutoff = False
        self._below_since: float | None = None
        self._last: float | None = None

    def update(self, v_in: float | None, now: float) -> None:
        """Feed the newest v_in (``None`` or non-finite readings are skipped)."""
        if v_in is None or not math.isfinite(v_in) or v_in <= 0.0:
            return
        if self.cells == 0:
            self.cells = detect_cells(v_in)
        if self.filtered is None or self._last is None:
            self.filtered = v_in
        else:
            dt = max(0.0, now - self._last)
            alpha = 1.0 - math.exp(-dt / self.config.battery_filter)
            self.filtered += alpha * (v_in - self.filtered)
        self._last = now
        if self.per_cell < self.config.battery_cutoff_cell:
            if self._below_since is None:
                self._below_since = now
            if now - self._below_since >= self.config.battery_sustain:
                self.cutoff = True
        else:
            self._below_since = None

    @property
    def per_cell(self) -> float:
        if self.filtered is None or self.cells == 0:
            return math.nan
        return self.filtered / self.cells

    @property
    def warning(self) -> bool:
        return self.cutoff or self.per_cell < self.config.battery_warn_cell

    @property
    def state(self) -> str:
        if self.filtered is None:
            return "unknown"
        level = "cut-off" if self.cutoff else "low" if self.warning else "ok"
        return f"{level} {self.per_cell:.2f} V/cell ({self.cells}S)"
