"""The fault latch: after any fault the car stays braked until the dead-man is re-pressed.

Auto-resume after a fault is forbidden (docs/safety.md#the-safety-rules, rule 2): a LiDAR that comes
back while the operator still holds the button must not start the car. The latch trips on
any fault and clears only when no fault is active *and* the dead-man is released, so the
next press is by construction a fresh one.
"""

from __future__ import annotations


class FaultLatch:
    def __init__(self, tripped: bool = True) -> None:
        # Tripped at start: a button held (or stuck) while the car boots does not arm it;
        # only the simulator's autodrive, which is never released, starts clear.
        self.tripped = tripped
        self.reason = "starting" if tripped else ""

    def update(self, faults: list[str], held: bool) -> bool:
        """Feed this tick's faults; ``True`` when moving is allowed (latch clear)."""
        if faults:
            self.tripped = True
            self.reason = faults[0]
        elif self.tripped and not held:
            self.tripped = False
            self.reason = ""
        return not self.tripped

    @property
    def state(self) -> str:
        if not self.tripped:
            return "clear"
        return f"latched: {self.reason}"
