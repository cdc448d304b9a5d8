"""Dead-man sources: the gamepad's manual and autonomous buttons and the HUD's heartbeat.

A dead-man is a *held* input: silence means released. The gamepad is read from its newest
state (a removed pad publishes "disconnected", which releases everything); the HUD sends
heartbeats that expire after a short time, so a dropped browser or network stops the car
without anyone noticing first. When a gamepad is connected it alone decides (the person
next to the car wins over a browser), and only one HUD client controls at a time.
"""

from __future__ import annotations

from dataclasses import dataclass

from carctl.config import SafetyConfig
from carctl.hw.gamepad import GamepadState


class HeartbeatSource:
    """The HUD's hold-to-drive button: beats from one controlling client, with an expiry.

    The web layer calls :meth:`beat` while the button is held (every ~50 ms) and
    :meth:`release` when it is let go. A second client is refused while the first one's
    beats are fresh, so two browsers never share the car.
    """

    def __init__(self, expiry: float = 0.2) -> None:
        self.expiry = expiry
        self.owner: str | None = None
        self._last = float("-inf")

    def beat(self, client_id: str, now: float) -> bool:
        """One heartbeat; ``False`` when another client holds the car."""
        if self.owner is not None and self.owner != client_id and self.held(now):
            return False
        self.owner = client_id
        self._last = now
        return True

    def release(self, client_id: str) -> None:
        """The client let go of the button (only the owner can release)."""
        if self.owner == client_id:
            self.owner = None
            self._last = float("-inf")

    def held(self, now: float) -> bool:
        return self.owner is not None and now - self._last <= self.expiry

    def age(self, now: float) -> float:
        return now - self._last


@dataclass(frozen=True)
class Deadman:
    """Which dead-man is held this tick, from which source."""

    manual: bool = False
    autonomous: bool = False
    source: str = "none"  # gamepad, hud, autodrive, none
    gamepad_lost: bool = False  # a pad that held a dead-man disappeared

    @property
    def held(self) -> bool:
        return self.manual or self.autonomous


def read_deadman(
    pad: GamepadState | None,
    previous: Deadman,
    heartbeat: HeartbeatSource,
    config: SafetyConfig,
    now: float,
    *,
    autodrive: bool = False,
) -> Deadman:
    """The dead-man state this tick; ``previous`` detects a pad lost while held."""
    if pad is not None and pad.connected:
        manual = pad.pressed(config.manual_button)
        auto = pad.pressed(config.autonomous_button)
        return Deadman(manual, auto and not manual, "gamepad")
    if previous.source == "gamepad" and previous.held:
        return Deadman(source="gamepad", gamepad_lost=True)
    if heartbeat.held(now):
        return Deadman(autonomous=True, source="hud")
    if autodrive:
        return Deadman(autonomous=True, source="autodrive")
    return Deadman()
