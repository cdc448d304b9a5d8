"""One control tick's safety decision: drive mode, the request to execute, and why.

The order is the rule book: faults brake (and latch), then a released dead-man brakes,
then a tripped latch waits for a fresh press, then the mode's own filters (battery,
emergency stop) may still refuse. Only a request that passed all of these reaches the
acceleration controller; ``request=None`` means brake and centre the steering.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from carctl.config import CarConfig, Config, SafetyConfig
from carctl.hw.gamepad import GamepadState
from carctl.hw.vesc import VescState
from carctl.messages import DriveRequest, Scan, finite_request
from carctl.safety.battery import BatteryGuard
from carctl.safety.deadman import Deadman, HeartbeatSource, read_deadman
from carctl.safety.estop import EmergencyStop
from carctl.safety.latch import FaultLatch
from carctl.safety.status import DriveMode
from carctl.safety.teleop import manual_request
from carctl.safety.watchdog import check_inputs

LOCKED, MANUAL, AUTONOMOUS = DriveMode.LOCKED, DriveMode.MANUAL, DriveMode.AUTONOMOUS


@dataclass(frozen=True)
class SafetyInputs:
    """Everything the supervisor looks at in one tick (newest values, with their stamps)."""

    now: float
    pad: GamepadState | None = None
    scan: Scan | None = None
    vesc: VescState | None = None
    vesc_connected: bool = False
    request: DriveRequest | None = None
    stage_errors: int = 0  # pipeline faults so far (exceptions, non-finite requests)
    stage_error: str = ""
    speed: float = 0.0  # commanded speed of the last tick
    steering: float = 0.0  # commanded steering of the last tick
    mu: float = 0.9


@dataclass(frozen=True)
class Decision:
    mode: DriveMode
    reason: str
    request: DriveRequest | None
    filters: dict[str, str] = field(default_factory=dict)
    faults: tuple[str, ...] = ()  # the faults found in this tick (each latches)
    estop: bool = False  # the emergency stop holds the car this tick


class Supervisor:
    """Holds the filters' state between ticks; :meth:`step` once per control tick."""

    def __init__(
        self,
        safety: SafetyConfig,
        car: CarConfig,
        *,
        mount_x: float = 0.0,
        autodrive: bool = False,
        heartbeat: HeartbeatSource | None = None,
    ) -> None:
        self.config = safety
        self.car = car
        self.autodrive = autodrive
        self.heartbeat = heartbeat or HeartbeatSource(safety.heartbeat_expiry)
        self.battery = BatteryGuard(safety)
        self.estop = EmergencyStop(safety, car, mount_x)
        self.latch = FaultLatch(tripped=not autodrive)
        self.deadman = Deadman()
        self.last_fault = ""
        self._seen_errors = 0
        self._pending: list[str] = []
        self._was_cutoff = False

    @classmethod
    def from_config(
        cls, config: Config, *, autodrive: bool = False, heartbeat: HeartbeatSource | None = None
    ) -> Supervisor:
        return cls(
            config.safety,
            config.car,
            mount_x=config.lidar.mount_x,
            autodrive=autodrive,
            heartbeat=heartbeat,
        )

    def report_fault(self, reason: str) -> None:
        """A fault found outside the supervisor (e.g. a non-finite motor command)."""
        self._pending.append(reason)

    def step(self, inp: SafetyInputs) -> Decision:
        now = inp.now
        dm = read_deadman(
            inp.pad, self.deadman, self.heartbeat, self.config, now, autodrive=self.autodrive
        )
        self.deadman = dm
        fresh_vesc = inp.vesc is not None and now - inp.vesc.stamp <= self.config.vesc_max_age
        if fresh_vesc and inp.vesc is not None:
            self.battery.update(inp.vesc.v_in, now)
        checked = check_inputs(inp.scan, inp.vesc, inp.vesc_connected, self.config, now)
        faults = self._pending + checked.faults
        self._pending = []
        if dm.gamepad_lost:
            faults.append("gamepad lost while holding the dead-man")
        if inp.stage_errors > self._seen_errors:
            self._seen_errors = inp.stage_errors
            faults.append(f"pipeline fault: {inp.stage_error}")
        if dm.autonomous and inp.request is not None and not finite_request(inp.request):
            faults.append("non-finite drive request")
        if self.battery.cutoff and not self._was_cutoff:
            self._was_cutoff = True
            faults.append("battery at cut-off")
        moving_speed = max(inp.speed, inp.vesc.speed if fresh_vesc and inp.vesc else 0.0)
        # The arc the driver asks for: after a braked tick the commanded steering is
        # centred, and a straight corridor would find the outer wall of the curve.
        # Its speed too: a driver already asking to slow down has the controller braking
        # at the tyres' limit; the stop is for one that keeps its speed toward an object.
        req = inp.request
        arc = inp.steering
        if req is not None and finite_request(req):
            arc = req.steering
            moving_speed = min(moving_speed, max(req.speed, 0.0))
        self.estop.update(inp.scan, moving_speed, inp.mu, now, arc)
        # The simulator's autodrive stands for an operator who re-presses as soon as the
        # fault is gone; every human source must really be released first.
        allowed = self.latch.update(faults, dm.held and dm.source != "autodrive")
        if faults:
            self.last_fault = faults[0]
        mode, reason, req = self._choose(inp, dm, faults, checked.waiting, allowed)
        return Decision(mode, reason, req, self._filters(faults), tuple(faults), self.estop.active)

    def _choose(
        self,
        inp: SafetyInputs,
        dm: Deadman,
        faults: list[str],
        waiting: list[str],
        allowed: bool,
    ) -> tuple[DriveMode, str, DriveRequest | None]:
        if faults:
            return LOCKED, faults[0], None
        if waiting:
            return LOCKED, waiting[0], None
        if not dm.held:
            return LOCKED, "ready: dead-man released", None
        if not allowed:
            return LOCKED, f"release and press the dead-man again ({self.latch.reason})", None
        if dm.manual and inp.pad is not None:
            cap = self.config.crawl_speed if self.battery.cutoff else None
            req = manual_request(
                inp.pad, inp.speed, inp.mu, self.car, self.config, inp.now, cap=cap
            )
            return MANUAL, "manual" + (" (battery crawl)" if cap is not None else ""), req
        if self.battery.cutoff:
            return LOCKED, "battery at cut-off: autonomous refused", None
        if self.estop.active:
            return AUTONOMOUS, f"emergency stop: {self.estop.state}", None
        if inp.request is None:
            return AUTONOMOUS, "no drive request yet", None
        return AUTONOMOUS, dm.source, inp.request

    def _filters(self, faults: list[str]) -> dict[str, str]:
        dm = self.deadman
        held = "manual" if dm.manual else "autonomous" if dm.autonomous else "released"
        return {
            "deadman": f"{held} ({dm.source})",
            "latch": self.latch.state,
            "watchdog": faults[0] if faults else "ok",
            "estop": self.estop.state,
            "battery": self.battery.state,
            "last_fault": self.last_fault,
        }
