"""Reading a recording back, also one that was never closed (a crash, a pulled battery).

The file is read record by record from the start (not through the summary at the end,
which a crashed recording lacks), in the order it was written: that order is the order
in which the car saw scans and parameter changes, which replay must repeat. A file cut
short yields everything up to the last complete chunk and says so (``complete`` False,
``problem`` why); a file that is not a recording at all raises :class:`RecordingError`.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.records import Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from carctl.errors import UsageError
from carctl.messages import Scan
from carctl.record import schemas
from carctl.record.schemas import RecordedCommand, RecordedOutput

MAGIC = b"\x89MCAP0\r\n"


class RecordingError(UsageError):
    """Not a readable recording; nothing to replay."""


@dataclass
class Step:
    """One pipeline step as recorded: the scan and, unless it was dropped, its output."""

    step: int
    time: float
    scan: Scan
    output: RecordedOutput | None = None


@dataclass(frozen=True)
class ParamEvent:
    """The full parameter set (``snapshot``) or the accepted changes (``change``)."""

    time: float
    kind: str
    values: dict[str, Any]


@dataclass
class Recording:
    path: Path
    events: list[Step | ParamEvent] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    control: list[tuple[float, dict[str, Any]]] = field(default_factory=list)
    commands: list[RecordedCommand] = field(default_factory=list)  # one per control tick
    vesc: list[tuple[float, dict[str, Any]]] = field(default_factory=list)  # as recorded
    complete: bool = False
    problem: str = ""

    @property
    def steps(self) -> list[Step]:
        return [e for e in self.events if isinstance(e, Step)]

    @property
    def snapshot(self) -> dict[str, Any] | None:
        for e in self.events:
            if isinstance(e, ParamEvent) and e.kind == "snapshot":
                return e.values
        return None

    @property
    def dropped(self) -> int:
        stats = self.metadata.get("carctl.stats", {})
        try:
            return int(stats.get("dropped", "0"))
        except ValueError:
            return 0


def read_recording(path: Path) -> Recording:
    """Everything replay needs from ``path``; partial when the file was cut short."""
    try:
        fh = path.open("rb")
    except OSError as exc:
        raise RecordingError(str(path), "", f"cannot read: {exc.strerror}") from None
    rec = Recording(path)
    with fh:
        head = fh.read(len(MAGIC))
        if not head:
            raise RecordingError(str(path), "", "empty file")
        if head != MAGIC:
            raise RecordingError(str(path), "", "not an MCAP file")
        fh.seek(0)
        try:
            _read(StreamReader(fh, record_size_limit=256 * 2**20), rec)
        except InvalidMagic:
            raise RecordingError(str(path), "", "not an MCAP file") from None
        except EndOfFile:  # ends where the last flush ended: a crash, or still recording
            if not rec.counts:
                raise RecordingError(str(path), "", "no messages (empty or just started)") from None
        except (McapError, EOFError, struct.error, ValueError, KeyError, TypeError) as exc:
            if not rec.counts:
                raise RecordingError(
                    str(path), "", f"no readable messages ({type(exc).__name__}: {exc})"
                ) from None
            rec.problem = f"cut short after {sum(rec.counts.values())} messages ({exc})"
        except Exception as exc:  # decompression errors of a torn chunk come in many types
            if not rec.counts:
                raise RecordingError(str(path), "", f"unreadable: {exc}") from None
            rec.problem = f"cut short after {sum(rec.counts.values())} messages ({exc})"
    if not rec.complete and not rec.problem:
        n = sum(rec.counts.values())
        rec.problem = f"not closed cleanly (no summary): read {n} messages up to the last flush"
    return rec


def _read(reader: StreamReader, rec: Recording) -> None:
    channels: dict[int, str] = {}
    pending: dict[int, Step] = {}
    for record in reader.records:
        if isinstance(record, Message):
            topic = channels.get(record.channel_id)
            if topic is None:
                raise McapError(f"message on unknown channel {record.channel_id}")
            _message(rec, topic, record.log_time / 1e9, json.loads(record.data), pending)
            rec.counts[topic] = rec.counts.get(topic, 0) + 1
        elif isinstance(record, Channel):
            channels[record.id] = record.topic
        elif isinstance(record, Metadata):
            rec.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, DataEnd | Footer):
            rec.complete = True
        elif isinstance(record, Schema):
            continue


def _message(
    rec: Recording, topic: str, t: float, data: dict[str, Any], pending: dict[int, Step]
) -> None:
    if topic == schemas.SCAN:
        n, scan = schemas.decode_scan(data)
        step = Step(n, t, scan)
        pending[n] = step
        rec.events.append(step)
    elif topic == schemas.DRIVER:
        out = schemas.decode_driver(data)
        found = pending.pop(out.step, None)
        if found is not None:
            found.output = out
    elif topic == schemas.PARAMS:
        values = data["values"]
        if not isinstance(values, dict):
            raise ValueError("parameter values must be an object")
        rec.events.append(ParamEvent(t, str(data["kind"]), values))
    elif topic == schemas.CONTROL:
        rec.control.append((t, data))
    elif topic == schemas.COMMAND:
        rec.commands.append(schemas.decode_command(t, data))
    elif topic == schemas.VESC:
        rec.vesc.append((t, data))
