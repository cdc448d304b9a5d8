"""The safety supervisor: dead-man sources, drive modes, safety filters and the fault latch.

Everything here is pure and synchronous (the caller passes the time), so each rule is
unit-tested on a stepped clock; :mod:`carctl.runtime.loops` feeds it once per control tick.
"""

from carctl.safety.battery import BatteryGuard
from carctl.safety.deadman import Deadman, HeartbeatSource, read_deadman
from carctl.safety.estop import EmergencyStop
from carctl.safety.latch import FaultLatch
from carctl.safety.supervisor import Decision, SafetyInputs, Supervisor

__all__ = [
    "BatteryGuard",
    "Deadman",
    "Decision",
    "EmergencyStop",
    "FaultLatch",
    "HeartbeatSource",
    "SafetyInputs",
    "Supervisor",
    "read_deadman",
]
