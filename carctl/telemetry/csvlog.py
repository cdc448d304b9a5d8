"""The run's telemetry as a ``;``-separated CSV file (the seed's format), safe to kill.

Why it looks like this:

- The control loop calls :meth:`CsvLog.write` at 20 Hz. A call formats one line into a
  memory buffer (tens of microseconds); every ``flush_interval`` (default 0.5 s) or
  64 KiB the buffer goes to the kernel in a single ``os.write`` of whole lines — a few kB
  into the page cache, no ``fsync`` (which can stall an SD card for hundreds of ms). So a
  ``kill -9`` loses at most the unflushed half second and the file ends on a complete
  line — or, when the kill lands inside a flush of several pages (the kernel stops a
  write between pages), on the start of one, which the reader drops; a power cut may lose
  what the kernel had not written back yet.
- A file is named ``{prefix}-{YYYYmmdd-HHMMSS}.csv`` from the start time the caller
  passes in (or is the path ``--telemetry FILE`` gives, see :meth:`CsvLog.to_file`).
  Past ``rotate_bytes`` it continues in ``…-part2.csv``, ``…-part3.csv`` with the header
  repeated, so no single file outgrows what a phone can download.
- Before each flush ``shutil.disk_usage`` (one ``statvfs``) checks the free space; below
  ``min_free_bytes``, or on any ``OSError``, logging stops for the rest of the run, the
  reason appears in :attr:`CsvLog.status`, and nothing is raised: a full SD card never
  stops the car.
"""

from __future__ import annotations

import glob
import math
import os
import re
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from types import TracebackType

from carctl.config import Config
from carctl.telemetry.columns import COLUMNS
from carctl.telemetry.stats import Cell, TelemetryRow

_PREFIX_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
# More digits where a 6-significant-digit value would lose milliseconds or millimetres.
_FIXED_COLUMNS = frozenset({"Time", "LapTime", "Distance", "SimX", "SimY"})
_CHUNK_BYTES = 64 * 1024


@dataclass(frozen=True, slots=True)
class CsvLogStatus:
    """What the HUD shows about the log: is it writing, where, and if not, why."""

    writing: bool
    path: Path | None
    files: tuple[Path, ...]
    rows_written: int
    rows_dropped: int
    bytes_written: int
    problem: str


def format_cell(value: Cell, fixed: bool = False) -> str:
    """One CSV field: empty for None, no separators or line breaks inside text."""
    if value is None:
        return ""
    if isinstance(value, str):
        return value.replace(";", ",").replace("\n", " ").replace("\r", " ")
    if isinstance(value, int):
        return str(value)
    if not math.isfinite(value):
        return ""
    return f"{value:.4f}" if fixed else f"{value:.6g}"


class CsvLog:
    """One run's CSV file(s); call :meth:`close` (or use ``with``) at the end of the run.

    ``CsvLog(data_dir, prefix, start)`` names the file itself and never overwrites (a second
    run in the same second gets ``…_2.csv``); :meth:`to_file` writes where ``--telemetry
    FILE`` says, replacing that file and its old parts.
    """

    def __init__(
        self,
        data_dir: Path,
        prefix: str,
        start: datetime,
        *,
        columns: Sequence[str] = COLUMNS,
        rotate_bytes: int = 64 * 1024 * 1024,
        min_free_bytes: int = 200 * 1024 * 1024,
        flush_interval: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not _PREFIX_RE.match(prefix):
            raise ValueError(f"telemetry prefix {prefix!r} is not a plain file name")
        self._setup(
            data_dir / f"{prefix}-{start:%Y%m%d-%H%M%S}.csv",
            False,
            columns,
            rotate_bytes,
            min_free_bytes,
            flush_interval,
            clock,
        )

    @classmethod
    def to_file(
        cls,
        path: Path,
        *,
        columns: Sequence[str] = COLUMNS,
        rotate_bytes: int = 64 * 1024 * 1024,
        min_free_bytes: int = 200 * 1024 * 1024,
        flush_interval: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
    ) -> CsvLog:
        """A log at exactly ``path`` (parts beside it as ``{stem}-part2{suffix}``)."""
        log = cls.__new__(cls)
        log._setup(path, True, columns, rotate_bytes, min_free_bytes, flush_interval, clock)
        return log

    @classmethod
    def for_config(
        cls,
        config: Config,
        start: datetime,
        *,
        path: Path | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> CsvLog:
        """The run's log as ``[telemetry]`` and ``[paths]`` say; ``path`` = ``--telemetry``."""
        t = config.telemetry
        if path is not None:
            return cls.to_file(
                path,
                rotate_bytes=t.rotate_bytes,
                min_free_bytes=t.min_free_bytes,
                flush_interval=t.flush_interval,
                clock=clock,
            )
        return cls(
            t.resolved_dir(config.paths),
            t.prefix,
            start,
            rotate_bytes=t.rotate_bytes,
            min_free_bytes=t.min_free_bytes,
            flush_interval=t.flush_interval,
            clock=clock,
        )

    def _setup(
        self,
        first: Path,
        overwrite: bool,
        columns: Sequence[str],
        rotate_bytes: int,
        min_free_bytes: int,
        flush_interval: float,
        clock: Callable[[], float],
    ) -> None:
        self._dir = first.parent
        self._stem = first.stem
        self._suffix = first.suffix or ".csv"
        self._overwrite = overwrite
        self._header = (";".join(columns) + "\n").encode()
        self._fixed = tuple(name in _FIXED_COLUMNS for name in columns)
        self._rotate_bytes = max(rotate_bytes, 2 * len(self._header))
        self._min_free = min_free_bytes
        self._flush_interval = flush_interval
        self._clock = clock
        self._buffer: list[str] = []
        self._buffered_bytes = 0
        self._buffered_rows = 0
        self._fd: int | None = None
        self._files: list[Path] = []
        self._file_bytes = 0
        self._rows_written = 0
        self._rows_dropped = 0
        self._bytes_written = 0
        self._problem = ""
        self._closed = False
        self._last_flush = clock()
        try:
            self._dir.mkdir(parents=True, exist_ok=True)
            if overwrite:
                self._remove_old_parts()
            if self._disk_ok():
                self._open_next()
        except OSError as exc:
            self._stop(f"cannot write {self._dir}: {exc.strerror or exc}")

    @property
    def status(self) -> CsvLogStatus:
        return CsvLogStatus(
            writing=self._fd is not None,
            path=self._files[-1] if self._files else None,
            files=tuple(self._files),
            rows_written=self._rows_written,
            rows_dropped=self._rows_dropped,
            bytes_written=self._bytes_written,
            problem=self._problem,
        )

    def write(self, row: TelemetryRow | Sequence[Cell]) -> None:
        """Queue one row; flushes when the interval has passed or the buffer is large."""
        if self._fd is None:
            self._rows_dropped += 1
            return
        cells = row.cells() if isinstance(row, TelemetryRow) else row
        line = ";".join(format_cell(c, f) for c, f in zip(cells, self._fixed, strict=False))
        self._buffer.append(line + "\n")
        self._buffered_bytes += len(line) + 1
        self._buffered_rows += 1
        if (
            self._buffered_bytes >= _CHUNK_BYTES
            or self._clock() - self._last_flush >= self._flush_interval
        ):
            self.flush()

    def flush(self) -> None:
        """Hand the buffered lines to the kernel (whole lines, one write per file)."""
        self._last_flush = self._clock()
        if not self._buffer:
            return
        data = "".join(self._buffer).encode()
        rows = self._buffered_rows
        self._buffer.clear()
        self._buffered_bytes = self._buffered_rows = 0
        if self._fd is None:
            self._rows_dropped += rows
            return
        try:
            if not self._disk_ok():
                self._rows_dropped += rows
                return
            if self._file_bytes + len(data) > self._rotate_bytes:
                self._open_next()
            self._write_all(data)
            self._rows_written += rows
        except OSError as exc:
            self._rows_dropped += rows
            self._stop(f"write failed: {exc.strerror or exc}")

    def close(self) -> None:
        """Flush and close; safe to call twice."""
        if self._closed:
            return
        self.flush()
        self._closed = True
        self._close_fd()

    def __enter__(self) -> CsvLog:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _disk_ok(self) -> bool:
        free = shutil.disk_usage(self._dir).free
        if free < self._min_free:
            self._stop(
                f"disk nearly full: {free / 1e6:.0f} MB free, below the "
                f"{self._min_free / 1e6:.0f} MB floor; telemetry stopped"
            )
            return False
        return True

    def _remove_old_parts(self) -> None:
        """Parts of an earlier log at the same path would read as part of this run."""
        pattern = re.compile(rf"^{re.escape(self._stem)}-part\d+{re.escape(self._suffix)}$")
        for old in self._dir.glob(f"{glob.escape(self._stem)}-part*"):
            if pattern.match(old.name):
                old.unlink()

    def _open_next(self) -> None:
        self._close_fd()
        part = len(self._files) + 1
        stem = self._stem if part == 1 else f"{self._stem}-part{part}"
        flags = os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_CLOEXEC
        flags |= os.O_TRUNC if self._overwrite else os.O_EXCL
        suffix = 1
        while True:
            name = stem if suffix == 1 else f"{stem}_{suffix}"
            path = self._dir / f"{name}{self._suffix}"
            try:
                fd = os.open(path, flags, 0o644)
                break
            except FileExistsError:
                suffix += 1
        if part == 1 and suffix > 1:
            self._stem = f"{self._stem}_{suffix}"  # its parts follow the name it got
        self._fd = fd
        self._files.append(path)
        self._file_bytes = 0
        self._write_all(self._header)

    def _write_all(self, data: bytes) -> None:
        assert self._fd is not None
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        self._file_bytes += len(data)
        self._bytes_written += len(data)

    def _stop(self, problem: str) -> None:
        self._problem = problem
        self._close_fd()

    def _close_fd(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            try:
                os.close(fd)
            except OSError as exc:
                self._problem = self._problem or f"close failed: {exc.strerror or exc}"
