"""Sliding-window mean, minimum and maximum over the last N samples, O(1) per sample.

The statistics run in the control process at 20 Hz for hours, so each update costs a few
deque operations instead of a pass over the window. The mean's running sum is rebuilt
from the window every N samples so rounding errors never accumulate over a long run.
"""

from __future__ import annotations

from collections import deque


class WindowMean:
    """Mean of the last ``size`` values (of fewer while the window fills)."""

    __slots__ = ("_since_rebuild", "_sum", "_values")

    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError(f"window size must be >= 1, not {size}")
        self._values: deque[float] = deque(maxlen=size)
        self._sum = 0.0
        self._since_rebuild = 0

    def push(self, value: float) -> float:
        """Add ``value`` and return the mean of the window including it."""
        values = self._values
        if len(values) == values.maxlen:
            self._sum -= values[0]
        values.append(value)
        self._since_rebuild += 1
        if self._since_rebuild >= len(values):
            self._sum = sum(values)
            self._since_rebuild = 0
        else:
            self._sum += value
        return self._sum / len(values)


class WindowExtreme:
    """Maximum (or minimum) of the last ``size`` values: a monotonic deque of candidates."""

    __slots__ = ("_candidates", "_count", "_sign", "_size")

    def __init__(self, size: int, *, minimum: bool = False) -> None:
        if size < 1:
            raise ValueError(f"window size must be >= 1, not {size}")
        self._size = size
        self._sign = -1.0 if minimum else 1.0
        # (index, signed value); values strictly decrease from left to right.
        self._candidates: deque[tuple[int, float]] = deque()
        self._count = 0

    def push(self, value: float) -> float:
        """Add ``value`` and return the extreme of the window including it."""
        signed = self._sign * value
        candidates = self._candidates
        while candidates and candidates[-1][1] <= signed:
            candidates.pop()
        candidates.append((self._count, signed))
        self._count += 1
        oldest_allowed = self._count - self._size
        while candidates[0][0] < oldest_allowed:
            candidates.popleft()
        return self._sign * candidates[0][1]
