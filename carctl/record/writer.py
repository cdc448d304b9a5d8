"""McapRecorder: the control loop hands over encoded messages, a thread writes the file.

Why it looks like this:

- The caller (the event loop) only appends ``(topic, time, bytes)`` to a deque: no lock,
  no syscall, no waking of the thread per message. The writer thread wakes every
  ``poll`` seconds, drains the deque into the MCAP writer, and every ``flush_interval``
  finishes the chunk and hands it to the kernel (no fsync, which can stall an SD card), so
  a crash loses at most that much and leaves a file the reader reads up to the cut.
- The deque is bounded for the bulky, frequent messages (scans, states): when the thread
  falls behind they are dropped and counted instead of growing memory. Rare messages the
  replay cannot do without (parameters, control status) are never dropped.
- ``lossless`` is for runs on a simulated clock (the fast simulator): there nothing is
  late when the caller waits, so a full queue makes it wait for the thread instead of
  dropping. A writer stalled on the disk then slows the run, not its replay.
- A clean :meth:`close` writes the summary (index, statistics) and the drop counts as
  metadata; the file, the thread and any error stay out of the caller's way: a full disk
  stops the recording, never the car.
"""

from __future__ import annotations

import logging
import shutil
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType, Writer

from carctl.record import schemas

log = logging.getLogger(__name__)

PROFILE = "carctl"


@dataclass
class RecorderStats:
    """What the HUD and the bench show: counts per outcome, bytes, and any problem."""

    queued: int = 0
    written: int = 0
    dropped: int = 0
    dropped_by_topic: dict[str, int] = field(default_factory=dict)
    bytes: int = 0
    problem: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {
            "queued": self.queued,
            "written": self.written,
            "dropped": self.dropped,
            "dropped_by_topic": dict(self.dropped_by_topic),
            "bytes": self.bytes,
            "problem": self.problem,
        }


Item = tuple[str, int, bytes, bool]  # topic, log time (ns), payload, droppable


class McapRecorder:
    """One recording file; :meth:`put` from the loop, :meth:`close` (or ``stop``) at the end."""

    def __init__(
        self,
        path: Path,
        *,
        metadata: dict[str, str] | None = None,
        max_queue: int = 512,
        flush_interval: float = 0.5,
        poll: float = 0.05,
        min_free_bytes: int = 0,
        compression: str = "lz4",
        lossless: bool = False,
    ) -> None:
        self.path = path
        self.lossless = lossless
        self.stats = RecorderStats()
        self._metadata = dict(metadata or {})
        self._max_queue = max_queue
        self._flush_interval = flush_interval
        self._poll = poll
        self._min_free = min_free_bytes
        self._compression = {
            "lz4": CompressionType.LZ4,
            "zstd": CompressionType.ZSTD,
            "none": CompressionType.NONE,
        }[compression]
        self._items: deque[Item] = deque()
        # Droppable items queued (counted by the loop) and written (by the thread): each
        # counter has one writer, so their difference is the backlog without a lock.
        self._bulk_in = 0
        self._bulk_out = 0
        self._closing = threading.Event()
        self._wake = threading.Event()  # set by close, or by a lossless caller that waits
        self._drained = threading.Condition()
        self._failed = False
        self._thread = threading.Thread(target=self._run, name=f"mcap {path.name}", daemon=True)
        self._thread.start()

    @property
    def closed(self) -> bool:
        return self._closing.is_set()

    def put(self, topic: str, seconds: float, payload: bytes, *, droppable: bool = True) -> bool:
        """Queue one message (O(1)); False when it was dropped (queue full or closed)."""
        return self.put_many(((topic, payload),), seconds, droppable=droppable)

    def put_many(
        self, messages: tuple[tuple[str, bytes], ...], seconds: float, *, droppable: bool = True
    ) -> bool:
        """Queue messages that belong together (a scan and its output): all or none."""
        if droppable and self.lossless:
            self._wait_for_room()
        if (
            self._closing.is_set()
            or self._failed
            or (droppable and self._bulk_in - self._bulk_out >= self._max_queue)
        ):
            self.stats.dropped += len(messages)
            for topic, _ in messages:
                by = self.stats.dropped_by_topic
                by[topic] = by.get(topic, 0) + 1
            return False
        ns = schemas.stamp_ns(seconds)
        for topic, payload in messages:
            self._items.append((topic, ns, payload, droppable))
        if droppable:
            self._bulk_in += len(messages)
        self.stats.queued += len(messages)
        return True

    def _wait_for_room(self) -> None:
        """Block until the backlog is below the bound (lossless only: a simulated clock)."""
        with self._drained:
            while (
                self._bulk_in - self._bulk_out >= self._max_queue
                and not self._closing.is_set()
                and not self._failed
                and self._thread.is_alive()
            ):
                self._wake.set()
                self._drained.wait(self._poll)

    def stop(self) -> None:
        """Ask the thread to drain, write the summary and close; returns at once."""
        self._closing.set()
        self._wake.set()

    def close(self, timeout: float = 10.0) -> RecorderStats:
        """Stop and wait for the file to be complete (blocks: not from the control loop)."""
        self.stop()
        self._thread.join(timeout)
        return self.stats

    def join(self, timeout: float | None = None) -> bool:
        self._thread.join(timeout)
        return not self._thread.is_alive()

    # ---- the writer thread ------------------------------------------------------------

    def _run(self) -> None:
        stream: IO[bytes] | None = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            stream = open(self.path, "wb")  # noqa: SIM115 - closed in finally
            writer = Writer(stream, compression=self._compression, chunk_size=4 * 1024 * 1024)
            channels = self._start(writer)
            next_flush = time.monotonic() + self._flush_interval
            while True:
                self._wake.wait(self._poll)
                self._wake.clear()
                closing = self._closing.is_set()
                self._drain(writer, channels)
                now = time.monotonic()
                if closing:
                    break
                if now >= next_flush:
                    self._flush(writer)
                    next_flush = now + self._flush_interval
            writer.add_metadata("carctl.stats", {k: str(v) for k, v in self._final().items()})
            writer.finish()  # type: ignore[no-untyped-call]
        except Exception as exc:  # a full disk, a vanished card: stop recording, not the car
            self._failed = True
            self.stats.problem = self.stats.problem or f"{type(exc).__name__}: {exc}"
            log.error("recording %s stopped: %s", self.path, self.stats.problem)
        finally:
            self._room_made()  # a waiting caller sees the failure
            if stream is not None:
                try:
                    stream.close()
                except OSError as exc:
                    self.stats.problem = self.stats.problem or f"close failed: {exc}"
            self._items.clear()

    def _start(self, writer: Writer) -> dict[str, int]:
        writer.start(profile=PROFILE, library="carctl")
        if self._metadata:
            writer.add_metadata("carctl", self._metadata)
        channels: dict[str, int] = {}
        for topic, schema in schemas.SCHEMAS.items():
            sid = writer.register_schema(
                name=str(schema["title"]), encoding="jsonschema", data=schemas.dumps(schema)
            )
            channels[topic] = writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid
            )
        return channels

    def _drain(self, writer: Writer, channels: dict[str, int]) -> None:
        items = self._items
        while items:
            topic, ns, payload, droppable = items.popleft()
            if droppable:
                self._bulk_out += 1
            writer.add_message(
                channel_id=channels[topic], log_time=ns, data=payload, publish_time=ns
            )
            self.stats.written += 1
            self.stats.bytes += len(payload)
        self._room_made()

    def _room_made(self) -> None:
        """Wake a lossless caller waiting in :meth:`_wait_for_room`."""
        if self.lossless:
            with self._drained:
                self._drained.notify_all()

    def _flush(self, writer: Writer) -> None:
        writer.flush()  # type: ignore[no-untyped-call]
        if self._min_free:
            free = shutil.disk_usage(self.path.parent).free
            if free < self._min_free:
                raise OSError(f"only {free / 1e6:.0f} MB free on the disk")

    def _final(self) -> dict[str, Any]:
        s = self.stats
        return {
            "written": s.written,
            "dropped": s.dropped,
            **{f"dropped{t.replace('/', '.')}": n for t, n in s.dropped_by_topic.items()},
        }
