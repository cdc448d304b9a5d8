"""A stand-in for systemd's notification socket: collects what carctl tells it."""

from __future__ import annotations

import asyncio
import os
import socket
import time
from collections.abc import Callable
from pathlib import Path


class NotifyServer:
    """Binds a datagram socket, plain (a path) or abstract (``@name``), like systemd's."""

    def __init__(self, address: str) -> None:
        self.address = address
        self.messages: list[tuple[float, dict[str, str]]] = []
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind("\0" + address[1:] if address.startswith("@") else address)
        self.sock.setblocking(False)

    @classmethod
    def abstract(cls) -> NotifyServer:
        return cls(f"@carctl-test-{os.getpid()}-{time.monotonic_ns()}")

    @classmethod
    def at(cls, folder: Path) -> NotifyServer:
        return cls(str(folder / "notify"))

    def drain(self) -> None:
        while True:
            try:
                data = self.sock.recv(4096)
            except BlockingIOError:
                return
            fields = dict(line.split("=", 1) for line in data.decode().splitlines())
            self.messages.append((time.monotonic(), fields))

    def count(self, key: str) -> int:
        self.drain()
        return sum(1 for _, m in self.messages if key in m)

    def first(self, key: str) -> dict[str, str] | None:
        self.drain()
        return next((m for _, m in self.messages if key in m), None)

    async def until(self, pred: Callable[[], bool], within: float = 20.0) -> None:
        async with asyncio.timeout(within):
            while not pred():  # noqa: ASYNC110 - datagrams, polled like the socket they are
                await asyncio.sleep(0.02)

    def close(self) -> None:
        self.sock.close()
        if not self.address.startswith("@"):
            Path(self.address).unlink(missing_ok=True)
