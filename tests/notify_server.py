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


class NotifyServer:
    """Binds a datagram socket, plain (a path) or abstract (``@name``), like systemd's."""

    def __init__(self, address: str) -> None:
        self.address = address
        self.messages: list[tuple[float, dict[str, str]]] = []
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind("\0" + address[1:] if address.startswith("@") else address)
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
            with self._lock:
                self.messages.append((time.monotonic(), fields))

    def drain(self, settle: float = 0.1) -> None:
        """Give datagrams already sent ``settle`` seconds to be read."""
        time.sleep(settle)

    def snapshot(self) -> list[dict[str, str]]:
        with self._lock:
            return [m for _, m in self.messages]

    def count(self, key: str) -> int:
        return sum(1 for m in self.snapshot() if key in m)

    def first(self, key: str) -> dict[str, str] | None:
        return next((m for m in self.snapshot() if key in m), None)

    async def until(self, pred: Callable[[], bool], within: float = 20.0) -> None:
        async with asyncio.timeout(within):
            while not pred():  # noqa: ASYNC110 - datagrams, read by the reader thread
                await asyncio.sleep(0.02)

    def close(self) -> None:
        self._closed.set()
        self._reader.join(timeout=1.0)
        self.sock.close()
        if not self.address.startswith("@"):
            Path(self.address).unlink(missing_ok=True)
