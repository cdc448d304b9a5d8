"""What the HUD needs from the car, and nothing more.

The HUD sits beside the runtime, not above it: it never imports the runtime, it reads the
car through this protocol. Everything here is a cheap, synchronous read of values the car
already holds (or one call into the dead-man source), so the feed and the handlers can
call it on the event loop without ever waiting for the car or making it wait.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol

from carctl.messages import DriveRequest, Scan
from carctl.safety.events import SafetyEvent
from carctl.telemetry import TelemetryFrame


class DeadmanSink(Protocol):
    """Where the HUD's hold-to-drive goes: the car's heartbeat dead-man source."""

    def hold_deadman(self, client: str, now: float) -> bool:
        """One beat of a held button at ``now`` (the supervisor's clock); ``False`` when
        another client holds the car."""
        ...

    def release_deadman(self, client: str) -> None:
        """The client let go (or went away): brake at the next tick, not after the expiry."""
        ...


class RecordSwitch(Protocol):
    """The recorder as the HUD's record button sees it."""

    @property
    def recording(self) -> bool: ...

    def start(self) -> object:
        """Start a recording under the data folder (no-op while one runs)."""
        ...

    def stop(self) -> object:
        """Stop the running recording (no-op when none runs)."""
        ...

    def status(self) -> Mapping[str, Any]:
        """JSON-ready state of the recorder for the HUD."""
        ...


class CarView(DeadmanSink, Protocol):
    """The running car as the HUD reads it."""

    def telemetry_frame(self) -> TelemetryFrame:
        """What the car knows now (commands, the driver's limit, the VESC's readings)."""
        ...

    def safety_filters(self) -> Mapping[str, str]:
        """Each safety filter's state after the last control tick (dead-man, latch, ...)."""
        ...

    def latest_scan(self) -> Scan | None:
        """The newest LiDAR scan, None before the first."""
        ...

    def latest_request(self) -> DriveRequest | None:
        """The driver's request for the newest scan (its debug overlay included)."""
        ...

    def record_switch(self) -> RecordSwitch | None:
        """The recorder the HUD's button switches; None when this car cannot record."""
        ...

    def safety_events(self) -> Sequence[SafetyEvent]:
        """Every safety event so far, oldest first; append-only (the HUD remembers how
        many it has shown and publishes only the newer ones)."""
        ...
