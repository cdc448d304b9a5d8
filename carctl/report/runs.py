"""Reading a run's telemetry: carctl's ``;`` CSV (with its ``-partN`` files) or a seed ``.dat``.

Both formats carry the same column names (the seed's ``.dat`` in lower case), so columns
are matched case-insensitively onto :data:`carctl.telemetry.columns.COLUMNS`. Lines with
the wrong number of fields — a half-written last line, a repeated header in a rotated
file — are skipped, so a log cut by ``kill -9`` or a full disk still reads.
"""

from __future__ import annotations

import gc
import math
import re
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from carctl.telemetry.columns import COLUMNS, TEXT_COLUMNS

FloatArray = npt.NDArray[np.float64]

_CANONICAL = {name.lower(): name for name in COLUMNS}
_PART_RE = re.compile(r"^(?P<stem>.+)-part(?P<n>\d+)$")


@dataclass
class Run:
    """One run's columns; numeric columns are converted on first use and cached."""

    name: str
    paths: tuple[Path, ...]
    raw: dict[str, list[str]]
    _numeric: dict[str, FloatArray] = field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return len(next(iter(self.raw.values()), []))

    def has(self, column: str) -> bool:
        """True if the column exists and holds at least one number."""
        if column not in self.raw or column in TEXT_COLUMNS:
            return False
        return bool(np.isfinite(self.column(column)).any())

    def column(self, column: str) -> FloatArray:
        """The column as floats (NaN where empty); all NaN if the run lacks it."""
        cached = self._numeric.get(column)
        if cached is not None:
            return cached
        cells = self.raw.get(column)
        if cells is None:
            values = np.full(len(self), math.nan)
        else:
            try:
                values = np.asarray(cells, dtype=np.float64)
            except ValueError:
                values = np.asarray([_to_float(c) for c in cells], dtype=np.float64)
        self._numeric[column] = values
        return values

    def text(self, column: str) -> list[str]:
        return self.raw.get(column, [""] * len(self))


def _to_float(cell: str) -> float:
    try:
        return float(cell)
    except ValueError:
        return math.nan


def run_parts(path: Path) -> list[Path]:
    """``path`` and its rotated continuations ``{stem}-part2.csv``, … in order."""
    parts = [path]
    if _PART_RE.match(path.stem):
        return parts
    numbered = []
    for sibling in path.parent.glob(f"{path.stem}-part*{path.suffix}"):
        match = _PART_RE.match(sibling.stem)
        if match and match["stem"] == path.stem:
            numbered.append((int(match["n"]), sibling))
    return parts + [p for _, p in sorted(numbered)]


def _read_lines(path: Path) -> list[str]:
    text = path.read_text(encoding="utf-8", errors="replace")
    lines = text.split("\n")
    # The last element is "" after a final newline, else a line cut short: drop it either way.
    return [line.strip() for line in lines[:-1] if line.strip()]


@contextmanager
def _gc_paused() -> Iterator[None]:
    """Millions of small strings make the cyclic GC rescan them over and over (3x slower)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def read_run(path: Path, name: str | None = None) -> Run:
    """Read a run (any format carctl or the seed wrote); raises ValueError if unusable."""
    with _gc_paused():
        return _read_run(path, name)


def _read_run(path: Path, name: str | None) -> Run:
    files = run_parts(path)
    header: list[str] | None = None
    sep: str | None = None
    rows: list[list[str]] = []
    for file in files:
        lines = _read_lines(file)
        if not lines:
            continue
        if header is None:
            sep = ";" if ";" in lines[0] else None
            header = [_CANONICAL.get(h.strip().lower(), h.strip()) for h in lines[0].split(sep)]
        width = len(header)
        first = lines[0].split(sep)
        body = (
            lines[1:]
            if [h.strip().lower() for h in first] == [h.lower() for h in header]
            else lines
        )
        for line in body:
            cells = line.split(sep)
            if len(cells) == width:
                rows.append(cells)
    if header is None:
        raise ValueError(f"{path}: empty file")
    if "Time" not in header or "Speed" not in header:
        raise ValueError(f"{path}: no Time and Speed columns; not a telemetry log")
    columns = list(zip(*rows, strict=True)) if rows else [() for _ in header]
    raw = {h: list(col) for h, col in zip(header, columns, strict=True)}
    return Run(name=name or path.stem, paths=tuple(files), raw=raw)


@dataclass(frozen=True)
class RunSummary:
    """The figures a report leads with, in SI units (m/s, m, s, m/s²)."""

    rows: int
    duration: float
    distance: float
    v_max: float
    v_avg: float
    a_min: float
    a_max: float
    laps: tuple[float, ...]
    v_max_measured: float | None
    v_avg_measured: float | None

    @property
    def best_lap(self) -> float | None:
        return min(self.laps) if self.laps else None

    @property
    def mean_lap(self) -> float | None:
        return sum(self.laps) / len(self.laps) if self.laps else None


def _finite(values: FloatArray) -> FloatArray:
    return values[np.isfinite(values)]


def _stat(values: FloatArray, fn: str) -> float:
    finite = _finite(values)
    if finite.size == 0:
        return math.nan
    return float(getattr(np, fn)(finite))


def lap_times(run: Run) -> tuple[float, ...]:
    """Completed laps: the LapTime where Lap goes up (else the Time between increments)."""
    if not run.has("Lap"):
        return ()
    lap = run.column("Lap")
    time = run.column("Time")
    lap_time = run.column("LapTime")
    ok = np.isfinite(lap)
    idx = np.flatnonzero(ok)
    if idx.size < 2:
        return ()
    steps = idx[1:][np.diff(lap[idx]) > 0]
    out: list[float] = []
    previous_t: float | None = None
    for i in steps:
        if math.isfinite(lap_time[i]):
            out.append(float(lap_time[i]))
        elif previous_t is not None:
            out.append(float(time[i]) - previous_t)
        previous_t = float(time[i])
    return tuple(out)


def summarize(run: Run) -> RunSummary:
    """v_max and v_avg over the samples (as the seed's report quotes them), distance, laps."""
    time = run.column("Time")
    speed = run.column("Speed")
    if run.has("Distance"):
        distance = _stat(run.column("Distance"), "max")
    else:
        dt = np.diff(time, prepend=time[:1])
        distance = float(np.nansum(np.abs(speed) * dt))
    measured = run.column("SpeedMeasured") if run.has("SpeedMeasured") else None
    accel = run.column("Acceleration")
    return RunSummary(
        rows=len(run),
        duration=_stat(time, "max") - _stat(time, "min") if len(run) else 0.0,
        distance=distance,
        v_max=_stat(speed, "max"),
        v_avg=_stat(speed, "mean"),
        a_min=_stat(accel, "min"),
        a_max=_stat(accel, "max"),
        laps=lap_times(run),
        v_max_measured=None if measured is None else _stat(measured, "max"),
        v_avg_measured=None if measured is None else _stat(measured, "mean"),
    )
