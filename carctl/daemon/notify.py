"""sd_notify in a few lines: datagrams to ``$NOTIFY_SOCKET``, a no-op without it.

No dependency (libsystemd's binding is a C build on the Jetson for four strings). A
leading ``@`` names a socket in Linux's abstract namespace. Sending never blocks the event
loop: the socket is non-blocking and a datagram systemd cannot take right now is dropped
and counted — the next status or watchdog ping replaces it anyway.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

log = logging.getLogger(__name__)


class Notifier:
    """Tells systemd how the service is doing (``Type=notify``); ``close`` is idempotent."""

    def __init__(self, address: str | None, watchdog_usec: int | None = None) -> None:
        self.address = address or None
        self.watchdog_usec = watchdog_usec
        self.sent = 0
        self.dropped = 0
        self._sock: socket.socket | None = None
        if self.address is not None:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.setblocking(False)

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> Notifier:
        """``$NOTIFY_SOCKET`` and ``$WATCHDOG_USEC`` as systemd sets them.

        ``$WATCHDOG_PID``, when set, names the process meant to ping; any other process
        (a child started by carctl) must not.
        """
        env = os.environ if env is None else env
        usec: int | None = None
        raw = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        if raw.isdigit() and int(raw) > 0 and (not pid or pid == str(os.getpid())):
            usec = int(raw)
        return cls(env.get("NOTIFY_SOCKET"), usec)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    @property
    def watchdog_interval(self) -> float | None:
        """Seconds between pings: half of ``WatchdogSec=``, as sd_watchdog_enabled advises."""
        return None if self.watchdog_usec is None else self.watchdog_usec / 2e6

    def notify(self, **fields: str | int) -> bool:
        """Send ``KEY=value`` lines (``notify(READY=1, STATUS="...")``); ``True`` if sent."""
        if self._sock is None or self.address is None:
            return False
        lines = []
        for key, value in fields.items():
            text = str(value).replace("\n", " ")  # one field per line, as the protocol says
            lines.append(f"{key}={text}")
        target = "\0" + self.address[1:] if self.address.startswith("@") else self.address
        try:
            self._sock.sendto("\n".join(lines).encode(), target)
        except OSError as exc:  # full queue (EAGAIN), nobody listening, socket gone
            self.dropped += 1
            if self.dropped == 1 or self.dropped % 100 == 0:
                log.warning(
                    "sd_notify to %s failed (%d so far): %s", self.address, self.dropped, exc
                )
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()
