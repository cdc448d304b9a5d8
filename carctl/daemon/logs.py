"""Logging: one line per event, ``key=value`` fields, levels from the configuration.

On a terminal each line carries its time; under systemd (``$JOURNAL_STREAM`` names our
stderr) the journal stamps lines itself, so the line starts with the syslog priority
``<N>`` instead, which journald turns into the entry's level (``journalctl -p warning``).
Nothing logs per scan or per tick: the hot paths count and the HUD shows the counts.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Mapping
from datetime import UTC, datetime
from typing import TextIO, get_args

from carctl.config import LogLevel

LEVELS: tuple[str, ...] = get_args(LogLevel)  # what [log] accepts, for --log-level too
SYSLOG_PRIORITY = {
    logging.DEBUG: 7,
    logging.INFO: 6,
    logging.WARNING: 4,
    logging.ERROR: 3,
    logging.CRITICAL: 2,
}
_STANDARD = frozenset(logging.makeLogRecord({}).__dict__) | {"message", "asctime"}


def _quote(value: object) -> str:
    text = str(value)
    if text and not any(c in text for c in ' "=\n\t'):
        return text
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


class EventFormatter(logging.Formatter):
    """``level=… logger=… msg="…"`` plus any ``extra=`` fields, on one line."""

    def __init__(self, *, journal: bool) -> None:
        super().__init__()
        self.journal = journal

    def format(self, record: logging.LogRecord) -> str:
        parts = [
            f"level={record.levelname.lower()}",
            f"logger={record.name}",
            f"msg={_quote(record.getMessage())}",
        ]
        parts += [f"{k}={_quote(v)}" for k, v in record.__dict__.items() if k not in _STANDARD]
        if record.exc_info:
            parts.append(f"exc={_quote(self.formatException(record.exc_info))}")
        line = " ".join(parts)
        if self.journal:
            priority = SYSLOG_PRIORITY.get(record.levelno, 6)
            return f"<{priority}>{line}"
        stamp = datetime.fromtimestamp(record.created, UTC).isoformat(timespec="milliseconds")
        return f"{stamp} {line}"


def under_journal(stream: TextIO, env: Mapping[str, str] | None = None) -> bool:
    """``$JOURNAL_STREAM`` is ``device:inode`` of the stream systemd connected to the
    journal; it only counts while our stderr is still that stream (not redirected)."""
    env = os.environ if env is None else env
    dev, _, ino = env.get("JOURNAL_STREAM", "").partition(":")
    if not (dev.isdigit() and ino.isdigit()):
        return False
    try:
        st = os.fstat(stream.fileno())
    except (OSError, ValueError, AttributeError):
        return False
    return st.st_dev == int(dev) and st.st_ino == int(ino)


class _EventHandler(logging.StreamHandler[TextIO]):
    """carctl's own handler, so a second configuration replaces exactly it."""


def configure_logging(
    level: str = "info",
    levels: Mapping[str, str] | None = None,
    *,
    stream: TextIO | None = None,
    env: Mapping[str, str] | None = None,
) -> logging.Handler:
    """Install one event-line handler on the root logger (replacing an earlier one of
    ours, never anybody else's, such as a test runner's); return it."""
    out = stream or sys.stderr
    handler = _EventHandler(out)
    handler.setFormatter(EventFormatter(journal=under_journal(out, env)))
    root = logging.getLogger()
    for old in [h for h in root.handlers if isinstance(h, _EventHandler)]:
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(level.upper())
    for name, value in (levels or {}).items():
        logging.getLogger(name).setLevel(value.upper())
    # aiohttp's access log is one line per HTTP request: the HUD polls, so not by default.
    if "aiohttp.access" not in (levels or {}):
        logging.getLogger("aiohttp.access").setLevel(logging.WARNING)
    return handler
