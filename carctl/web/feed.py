"""The runtime → HUD feed: a telemetry row every interval and the newest scan with its request.

A separate task reading what the runtime already holds (its telemetry frame, status,
newest scan and drive request), so the control loop and the pipeline never call into the
web layer. Its own :class:`TelemetryStats` keeps the HUD's rows independent of whether a
CSV is being written.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any, Protocol

from carctl.messages import DriveRequest, Scan
from carctl.record.recorder import RunRecorder
from carctl.safety.deadman import HeartbeatSource
from carctl.safety.status import ControlStatus
from carctl.telemetry import TelemetryFrame
from carctl.telemetry.stats import TelemetryStats
from carctl.web.hub import HudHub


class CarView(Protocol):
    """What the HUD reads of the car (the runtime satisfies it; the HUD never imports it)."""

    @property
    def status(self) -> ControlStatus: ...

    @property
    def request(self) -> DriveRequest | None: ...

    @property
    def heartbeat(self) -> HeartbeatSource: ...

    @property
    def recorder(self) -> RunRecorder: ...

    def latest_scan(self) -> Scan | None: ...

    def telemetry_frame(self) -> TelemetryFrame: ...


def hud_row(frame_row: dict[str, Any], filters: dict[str, str]) -> dict[str, Any]:
    """A telemetry row plus what the HUD shows beside it: the dead-man and each filter."""
    row = dict(frame_row)
    row["Deadman"] = filters.get("deadman", "")
    for name, state in filters.items():
        row[f"Filter.{name}"] = state
    return row


async def feed(
    hub: HudHub,
    runtime: CarView,
    stats: TelemetryStats,
    interval: float,
    frame: Callable[[], TelemetryFrame] | None = None,
) -> None:
    """Publish until cancelled; ``frame`` adds e.g. the simulator's truth to the runtime's."""
    make_frame = frame or runtime.telemetry_frame
    while True:
        row = stats.update(make_frame()).as_dict()
        hub.publish_telemetry(hud_row(row, runtime.status.filters))
        scan = runtime.latest_scan()
        if scan is not None:
            hub.publish_scan(scan, runtime.request)
        await asyncio.sleep(interval)
