"""The whole stack against the simulated car in real time, with a scripted gamepad, for
fault injection: it records every motor command with its clock time and tick number."""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

from carctl.clock import MonotonicClock
from carctl.config import Config
from carctl.hw.gamepad import (
    ABS_RZ,
    EV_ABS,
    EV_KEY,
    EventSource,
    Gamepad,
    GamepadState,
    ScriptedSource,
    xbox_info,
)
from carctl.messages import MotorCommand
from carctl.params import ParamStore
from carctl.runtime.loops import Runtime
from carctl.sim.devices import SimulatedCar
from carctl.sim.track import load_track
from carctl.sim.world import World
from carctl.stack.simulated import config_for_fakes
from tests.ticks import ControlTicks

BUTTON_CODES = {"lb": 310, "rb": 311}
RESUME_TRIES = 3
JITTER = 0.15  # s a loaded 2-core machine (other test runs beside) may stall the loop


@dataclass(frozen=True)
class Sent:
    t: float
    tick: int
    braking: bool
    fault: str  # the fault latched in this tick's decision ("" when clear)
    scan_age: float  # of the newest LiDAR scan at this tick
    vesc_age: float  # of the newest VESC state at this tick
    speed: float  # m/s the command asks for (0 when braking)
    mono: float  # the process's time.monotonic() when it was sent (real-time budgets)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def record(name: str, seconds: float, ticks: int | None = None, note: str = "") -> None:
    """Append a measured reaction time to $CARCTL_SAFETY_TABLE (the README table)."""
    path = os.environ.get("CARCTL_SAFETY_TABLE")
    if path:
        with open(path, "a", encoding="utf-8") as f:
            t = "" if ticks is None else str(ticks)
            f.write(f"{name}|{seconds * 1000:.1f}|{t}|{note}\n")


def base_config(**safety: Any) -> Config:
    cfg = Config()
    # Each test injects one fault and checks that it is the one that braked; the emergency
    # stop (on by default, tested on its own) must not brake first near a wall.
    safety = {"emergency_stop": False, **safety}
    return cfg.model_copy(
        update={
            "safety": cfg.safety.model_copy(update=safety),
            "lidar": cfg.lidar.model_copy(update={"reconnect_max": 0.2, "scan_timeout": 0.3}),
            "vesc": cfg.vesc.model_copy(update={"reconnect_max": 0.2}),
            "gamepad": cfg.gamepad.model_copy(update={"rescan_interval": 0.05}),
            # `carctl run` serves the HUD; any free loopback port, so tests never collide.
            "web": cfg.web.model_copy(update={"port": 0}),
        }
    )


class Rig:
    def __init__(
        self, tmp_path: Path, *, config: Config | None = None, pad: bool = True, seed: int = 3
    ) -> None:
        self.base = config or base_config()
        self.world = World(load_track("seed"), self.base, seed=seed)
        self.car = SimulatedCar(
            self.world, MonotonicClock(), lidar_port=free_port(), vesc_link=tmp_path / "vesc"
        )
        # As in `carctl sim`: the car's software runs on the simulated world's time, so a
        # stall of this shared machine pauses the world instead of ageing a scan.
        self.clock = self.car.device_clock
        self.pads: list[ScriptedSource] = [ScriptedSource(xbox_info())] if pad else []
        self.sent: list[Sent] = []
        self.runtime: Runtime | None = None
        self.braked_at = float("inf")  # the first brake command after the fault
        self.braked_tick = 1 << 62  # its tick: the order of commands, exact on any clock
        self.brake_fault = ""
        self.control: ControlTicks | None = None

    @property
    def rt(self) -> Runtime:
        assert self.runtime is not None
        return self.runtime

    @property
    def pad(self) -> ScriptedSource:
        return self.pads[-1]

    def discover(self) -> list[EventSource]:
        return [p for p in self.pads if not p.gone]

    def gamepad(self, config: Config) -> Gamepad:
        return Gamepad(config.gamepad, self.clock, discover=self.discover)

    def runtime_config(self) -> Config:
        return config_for_fakes(self.base, self.car)

    async def __aenter__(self) -> Rig:
        await self.car.start()
        config = self.runtime_config()
        store = ParamStore()
        store.set("general.driver", "wf5")
        self.runtime = Runtime(config, store, self.clock, gamepad=self.gamepad(config))
        self.watch(self.runtime)
        await self.runtime.start()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self.runtime is not None:
            await self.runtime.stop()
        await self.car.stop()

    def watch(self, runtime: Runtime) -> None:
        """Record every command the control loop hands to the VESC client."""
        send = runtime.vesc.send

        def recording(cmd: MotorCommand) -> bool:
            braking = cmd.brake_current is not None
            fault = runtime.supervisor.latch.reason
            now = self.clock.now()
            scan, vesc = runtime.lidar.latest, runtime.vesc.latest
            scan_age = now - scan.stamp if scan else float("inf")
            vesc_age = now - vesc.stamp if vesc else float("inf")
            speed = runtime.config.car.erpm_to_speed(cmd.erpm or 0.0)
            mono = time.monotonic()
            self.sent.append(
                Sent(now, runtime.ticks, braking, fault, scan_age, vesc_age, speed, mono)
            )
            return send(cmd)

        runtime.vesc.send = recording  # type: ignore[method-assign,assignment]
        self.control = ControlTicks(runtime)

    # --- the operator ---------------------------------------------------------------------

    def button(self, name: str, down: bool) -> None:
        self.pad.push((EV_KEY, BUTTON_CODES[name], int(down)))

    def throttle(self, value: float) -> None:
        self.pad.push((EV_ABS, ABS_RZ, round(value * 1023)))

    def plug_in(self) -> None:
        self.pads.append(ScriptedSource(xbox_info()))

    async def until(self, pred: Callable[[], bool], within: float = 4.0) -> None:
        """Until ``pred`` (on the world's and the runtime's state) holds after a tick."""
        assert self.control is not None
        await self.control.until(pred, within)

    async def ticks(self, n: int) -> None:
        """Until the control loop has sent ``n`` more commands."""
        assert self.control is not None
        await self.control.wait(n)

    def held(self, name: str) -> bool:
        s = self.rt.gamepad.latest
        return s is not None and s.pressed(name)

    async def press(self, name: str = "rb") -> None:
        """A fresh press: release first (re-arms the latch), then hold."""
        self.button(name, False)
        await self.until(lambda: not self.held(name))
        await self.ticks(3)  # the supervisor sees the release
        self.button(name, True)
        await self.until(lambda: self.held(name))

    async def resume(self, button: str = "rb") -> None:
        """A fresh press that drives again. On a loaded machine a LiDAR stall can trip the
        latch again during the press; the operator then presses once more, as on the car."""
        for _ in range(RESUME_TRIES - 1):
            await self.press(button)
            try:
                await self.until(self.moved_after_brake, within=2.0)
                return
            except TimeoutError:
                continue
        await self.press(button)
        await self.until(self.moved_after_brake, within=2.0)

    async def drive(self, speed: float = 2.0, button: str = "rb") -> None:
        """Press and get up to ``speed``; pressed again if a stall tripped the latch."""
        await self.until(lambda: "waiting" not in self.rt.status.reason)
        for attempt in range(RESUME_TRIES):
            await self.press(button)
            try:
                await self.until(lambda: self.world.state.speed > speed, within=5.0)
                return
            except TimeoutError:
                if attempt == RESUME_TRIES - 1:
                    raise

    # --- measurements ---------------------------------------------------------------------

    def mark(self) -> tuple[float, int]:
        return self.clock.now(), self.rt.ticks

    def mark_pad(self, pred: Callable[[GamepadState], bool]) -> list[tuple[float, int]]:
        """Marks the moment the gamepad driver publishes the first state matching ``pred``
        (the input reaching carctl), filled in as it happens."""
        marks: list[tuple[float, int]] = []
        latest = self.rt.gamepad.state
        publish = latest.publish

        def spy(state: GamepadState) -> None:
            if not marks and pred(state):
                marks.append(self.mark())
            publish(state)

        latest.publish = spy  # type: ignore[method-assign,assignment]
        return marks

    async def brake_after(
        self,
        mark: tuple[float, int],
        within: float = 3.0,
        cause: Callable[[Sent], bool] | None = None,
    ) -> tuple[float, int]:
        """Seconds and ticks from ``mark`` to the first brake command after it (for which
        ``cause`` holds); its fault is kept in :attr:`brake_fault`."""
        t0, tick0 = mark

        def first() -> Sent | None:
            return next(
                (
                    s
                    for s in self.sent
                    if s.tick >= tick0 and s.t >= t0 and s.braking and (cause is None or cause(s))
                ),
                None,
            )

        await self.until(lambda: first() is not None, within)
        s = first()
        assert s is not None
        self.braked_at = s.t
        self.braked_tick = s.tick
        self.brake_fault = s.fault
        return s.t - t0, s.tick - tick0 + 1

    def drove_stale(self, t0: float, scan_limit: float, vesc_limit: float) -> bool:
        """Exact, however late the loop woke: did any tick after ``t0`` send a driving
        command with an input older than its limit?"""
        return any(
            not s.braking and (s.scan_age > scan_limit or s.vesc_age > vesc_limit)
            for s in self.sent
            if s.t >= t0
        )

    def moved_since(self, t0: float) -> bool:
        return any(not s.braking for s in self.sent if s.t >= t0)

    def moved_after_brake(self) -> bool:
        # By tick, not time: on the world's clock two ticks can share a timestamp, and the
        # driving tick just before the brake must not count as one after it.
        return any(not s.braking for s in self.sent if s.tick > self.braked_tick)

    async def stays_braked(self, ticks: int = 50) -> None:
        """Since the fault's brake, for ``ticks`` more control ticks, whatever came back: no
        motor command moved the car."""
        await self.ticks(ticks)
        assert not self.moved_after_brake()
        assert self.rt.status.mode == "LOCKED"
