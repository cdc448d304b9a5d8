"""The service's view of the runtime for systemd: READY, STATUS, WATCHDOG, STOPPING.

The watchdog ping is the point of ``WatchdogSec=``: it must mean "the control loop ticks",
not "the process exists". So the ping comes from this task only when the control loop has
ticked since the last ping and its newest tick is recent. A blocked event loop stops this
task too; a dead or hung control task stops the pings while the loop runs on. Either way
systemd kills and restarts carctl, and the VESC's own timeout stops the motor meanwhile.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Protocol

from carctl.clock import Clock
from carctl.daemon.notify import Notifier
from carctl.safety.status import ControlStatus

log = logging.getLogger(__name__)

STATUS_PERIOD = 1.0  # s between STATUS checks (sent only when the text changes)
STALL_AFTER = 0.25  # s without a control tick: the loop is stalled (25 missed ticks)
POLL = 0.1  # s between looks at the runtime (READY comes this soon after the devices)


class _Latest(Protocol):
    @property
    def latest(self) -> object | None: ...


class _Connected(Protocol):
    @property
    def connected(self) -> bool: ...


class Monitored(Protocol):
    """What the monitor reads of :class:`carctl.runtime.loops.Runtime`."""

    clock: Clock

    @property
    def ticks(self) -> int: ...

    @property
    def status(self) -> ControlStatus: ...

    @property
    def lidar(self) -> _Latest: ...

    @property
    def vesc(self) -> _Latest: ...

    @property
    def gamepad(self) -> _Connected: ...


@dataclass
class MonitorState:
    ready: bool = False
    pings: int = 0
    missed: int = 0  # checks that found the loop stalled
    status: str = ""
    mode: str = ""  # the drive mode the last STATUS told


def device_words(runtime: Monitored) -> str:
    lidar = "ok" if runtime.lidar.latest is not None else "waiting"
    vesc = "ok" if runtime.vesc.latest is not None else "waiting"
    pad = "connected" if runtime.gamepad.connected else "none"
    return f"LiDAR {lidar}, VESC {vesc}, gamepad {pad}"


def status_line(runtime: Monitored) -> str:
    """One line for ``systemctl status``: mode and why, devices, battery."""
    st = runtime.status
    text = f"{st.mode} ({st.reason}); {device_words(runtime)}"
    vesc = runtime.vesc.latest
    v_in = getattr(vesc, "v_in", None)
    if isinstance(v_in, float):
        battery = st.filters.get("battery", "")
        text += f"; battery {v_in:.1f} V" + (f" {battery}" if battery else "")
    return text


class ServiceMonitor:
    """Runs as the named task "systemd watchdog" beside the runtime's own tasks."""

    def __init__(
        self,
        notifier: Notifier,
        runtime: Monitored,
        *,
        ready_timeout: float,
        stall_after: float = STALL_AFTER,
    ) -> None:
        self.notifier = notifier
        self.runtime = runtime
        self.ready_timeout = ready_timeout
        self.stall_after = stall_after
        self.state = MonitorState()
        self._last_ticks = -1

    def ticking(self) -> bool:
        """``True`` when the control loop ticked since the last check, and lately."""
        rt = self.runtime
        fresh = rt.clock.now() - rt.status.time <= self.stall_after
        moved = rt.ticks > self._last_ticks
        self._last_ticks = rt.ticks
        return fresh and moved

    def devices_up(self) -> bool:
        return self.runtime.lidar.latest is not None and self.runtime.vesc.latest is not None

    async def run(self) -> None:
        """READY once the LiDAR and the VESC answer (or after ``ready_timeout``, degraded:
        a car without its LiDAR still needs its braking loop and its HUD to show why, and a
        restart would not plug the cable in); then ping and report until cancelled."""
        clock = self.runtime.clock
        started = clock.now()
        interval = self.notifier.watchdog_interval
        next_ping = started + (interval or 0.0)
        next_status = started + STATUS_PERIOD
        while True:
            await clock.sleep(POLL)
            now = clock.now()
            if interval is not None and now >= next_ping:
                next_ping = now + interval
                self._ping(now)
            if not self.state.ready and (self.devices_up() or now - started >= self.ready_timeout):
                self._ready(now - started)
            # A new drive mode shows at once; the rest (battery, devices) once a second.
            moved = self.runtime.status.mode != self.state.mode
            if self.state.ready and (moved or now >= next_status):
                next_status = now + STATUS_PERIOD
                self._status()

    def _ping(self, now: float) -> None:
        if self.ticking():
            self.notifier.notify(WATCHDOG=1)
            self.state.pings += 1
            return
        self.state.missed += 1
        log.error(
            "control loop stalled (last tick %.2f s ago): withholding the watchdog ping",
            now - self.runtime.status.time,
        )

    def _ready(self, after: float) -> None:
        self.state.ready = True
        line = status_line(self.runtime)
        self.state.status = line
        self.state.mode = self.runtime.status.mode
        if self.devices_up():
            log.info("ready after %.1f s: %s", after, line)
        else:
            log.warning("ready without all devices after %.1f s: %s", after, line)
        self.notifier.notify(READY=1, STATUS=line)

    def _status(self) -> None:
        line = status_line(self.runtime)
        self.state.mode = self.runtime.status.mode
        if line != self.state.status:
            self.state.status = line
            self.notifier.notify(STATUS=line)

    def stopping(self) -> None:
        """First thing on the way out, so ``systemctl status`` says why it is going."""
        self.notifier.notify(STOPPING=1, STATUS="stopping: braking, then closing the devices")
