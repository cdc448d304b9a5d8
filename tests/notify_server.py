"""A stand-in for systemd's notification socket: collects what carctl tells it.

It reads continuously in a thread of its own, as systemd does: a Unix datagram socket
queues only ``net.unix.max_dgram_qlen`` (10) datagrams, and carctl's non-blocking sender
drops (and counts) what does not fit — a test that read only now and then would lose the
last message, not carctl.
"""

from __future__ import annotations

import asyncio
import os
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path

DRAIN = "X_TEST_DRAIN"  # a key systemd does not know: this side's own marker


class NotifyServer:
    """Binds a datagram socket, plain (a path) or abstract (``@name``), like systemd's."""

    def __init__(self, address: str) -> None:
        self.address = address
        self.messages: list[tuple[float, dict[str, str]]] = []
        self._lock = threading.RLock()
        self._arrived = threading.Condition(self._lock)  # notified for every datagram
        self._closed = threading.Event()
        self._drains = 0
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._bound = "\0" + address[1:] if address.startswith("@") else address
        self.sock.bind(self._bound)
        self.sock.settimeout(0.05)
        self._reader = threading.Thread(target=self._read, daemon=True, name="notify reader")
        self._reader.start()

    @classmethod
    def abstract(cls) -> NotifyServer:
        return cls(f"@carctl-test-{os.getpid()}-{time.monotonic_ns()}")

    @classmethod
    def at(cls, folder: Path) -> NotifyServer:
        return cls(str(folder / "notify"))

    def _read(self) -> None:
        while not self._closed.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return  # closed
            fields = dict(line.split("=", 1) for line in data.decode().splitlines())
            with self._arrived:
                self.messages.append((time.monotonic(), fields))
                self._arrived.notify_all()

    def drain(self, within: float = 5.0) -> None:
        """Until every datagram sent before this call has been read: a marker sent now
        queues behind them (one socket, one queue, in order) and is waited for."""
        self._drains += 1
        marker = {DRAIN: str(self._drains)}
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as out:
            out.sendto(f"{DRAIN}={self._drains}".encode(), self._bound)
        with self._arrived:
            seen = self._arrived.wait_for(lambda: marker in self._all(), within)
        assert seen, "the notify reader did not catch up"

    def _all(self) -> list[dict[str, str]]:
        with self._lock:
            return [m for _, m in self.messages]

    def snapshot(self) -> list[dict[str, str]]:
        """What carctl sent, in order (without this side's drain markers)."""
        return [m for m in self._all() if DRAIN not in m]

    def count(self, key: str) -> int:
        return sum(1 for m in self.snapshot() if key in m)

    def first(self, key: str) -> dict[str, str] | None:
        return next((m for m in self.snapshot() if key in m), None)

    async def until(self, pred: Callable[[], bool], within: float = 20.0) -> None:
        """Until ``pred`` holds, looked at after every datagram (the wait runs in a thread,
        so the event loop, and carctl on it, go on meanwhile)."""

        def wait() -> bool:
            with self._arrived:
                return self._arrived.wait_for(pred, within)

        if not await asyncio.to_thread(wait):
            raise TimeoutError(f"no datagram made the condition true within {within} s")

    def close(self) -> None:
        self._closed.set()
        self._reader.join(timeout=1.0)
        self.sock.close()
        if not self.address.startswith("@"):
            Path(self.address).unlink(missing_ok=True)
