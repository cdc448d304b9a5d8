"""Rate limits and a rate-limited log, so no client can buy more of the car's loop than
its share.

Each client (a websocket, or an address over HTTP) has a token bucket: ``rate`` per second
sustained, ``burst`` at once. A client over its rate is throttled (a websocket's next
message waits for its turn, which TCP passes back to the sender; an HTTP request is
answered 429 without being handled). One that stays over it for ``grace`` seconds is
disconnected. Both are counted, for /api/stats and the bench.
"""

from __future__ import annotations

import enum
import logging
import time
from collections.abc import Callable


class Verdict(enum.Enum):
    OK = "ok"
    THROTTLE = "throttle"
    DISCONNECT = "disconnect"


class TokenBucket:
    """``take`` always spends a token; the bucket may go into debt down to ``-burst``, so a
    client kept waiting for its turn is paced at exactly ``rate``."""

    def __init__(self, rate: float, burst: float, now: float, grace: float = 2.0) -> None:
        self.rate = rate
        self.burst = burst
        self.grace = grace
        self.tokens = burst
        self.stamp = now
        self.over_since: float | None = None

    def take(self, now: float) -> tuple[Verdict, float]:
        """(verdict, seconds to wait before this message is one within the rate)."""
        self.tokens = min(self.burst, self.tokens + (now - self.stamp) * self.rate)
        self.stamp = now
        self.tokens = max(-self.burst, self.tokens - 1.0)
        if self.tokens >= 0.0:
            self.over_since = None
            return Verdict.OK, 0.0
        wait = -self.tokens / self.rate
        if self.over_since is None:
            self.over_since = now
        if now - self.over_since >= self.grace:
            return Verdict.DISCONNECT, wait
        return Verdict.THROTTLE, wait


class AddressLimiter:
    """One bucket per client address; addresses quiet for a minute are forgotten, and the
    table never holds more than ``max_addresses`` (the quietest go first)."""

    FORGET_S = 60.0

    def __init__(
        self,
        rate: float,
        burst: float,
        *,
        grace: float = 2.0,
        max_addresses: int = 1024,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.rate, self.burst, self.grace = rate, burst, grace
        self.max_addresses = max_addresses
        self.clock = clock
        self._buckets: dict[str, TokenBucket] = {}

    def banned(self, address: str) -> bool:
        """Over its rate for longer than the grace, and still in debt: new connections
        from it are refused at once, before a byte of HTTP is parsed."""
        bucket = self._buckets.get(address)
        if bucket is None or bucket.over_since is None:
            return False
        now = self.clock()
        tokens = bucket.tokens + (now - bucket.stamp) * bucket.rate
        return tokens < 0.0 and now - bucket.over_since >= bucket.grace

    def take(self, address: str) -> tuple[Verdict, float]:
        now = self.clock()
        bucket = self._buckets.get(address)
        if bucket is None:
            if len(self._buckets) >= self.max_addresses:
                self._forget(now)
            bucket = self._buckets[address] = TokenBucket(self.rate, self.burst, now, self.grace)
        return bucket.take(now)

    def _forget(self, now: float) -> None:
        quiet = [a for a, b in self._buckets.items() if now - b.stamp > self.FORGET_S]
        for address in quiet:
            del self._buckets[address]
        if len(self._buckets) >= self.max_addresses:  # all recent: drop the quietest half
            ordered = sorted(self._buckets, key=lambda a: self._buckets[a].stamp)
            for address in ordered[: len(ordered) // 2 + 1]:
                del self._buckets[address]


class ClientLog:
    """Log lines caused by clients: at most ``lines`` per ``per`` seconds, one line each and
    never a traceback; the rest are counted and summed up in the next window's first line."""

    def __init__(
        self,
        logger: logging.Logger,
        *,
        lines: int = 5,
        per: float = 60.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.logger, self.lines, self.per, self.clock = logger, lines, per, clock
        self._window = float("-inf")
        self._used = 0
        self.suppressed = 0  # in the current window
        self.total_suppressed = 0

    def warning(self, msg: str, *args: object) -> None:
        self.log(logging.WARNING, msg, *args)

    def log(self, level: int, msg: str, *args: object) -> None:
        now = self.clock()
        if now - self._window >= self.per:
            if self.suppressed:
                self.logger.warning(
                    "%d more client problems in the last %.0f s not logged",
                    self.suppressed,
                    self.per,
                )
            self._window, self._used, self.suppressed = now, 0, 0
        if self._used >= self.lines:
            self.suppressed += 1
            self.total_suppressed += 1
            return
        self._used += 1
        self.logger.log(level, msg, *args)
