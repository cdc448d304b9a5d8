"""Xbox gamepad over Linux evdev: discovery, mapping profiles, normalised state, hot-plug.

Events come from an :class:`EventSource` so tests and the simulator can feed recorded
sequences without ``/dev/input``. Axis ranges always come from the device's absinfo. A
removed pad (ENODEV) is published as disconnected at once; silence is not loss, because an
idle pad sends nothing — the dead-man is a held button, and "no device" means released.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import os
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from carctl.clock import Clock
from carctl.config import GamepadConfig
from carctl.hw.latest import Latest
from carctl.tasks import cancel_and_wait

log = logging.getLogger(__name__)

InputEvent = tuple[int, int, int]
"""(type, code, value) as in ``struct input_event``."""

EV_SYN, EV_KEY, EV_ABS = 0x00, 0x01, 0x03
SYN_REPORT, SYN_DROPPED = 0, 3
ABS_X, ABS_Y, ABS_Z, ABS_RX, ABS_RY, ABS_RZ = 0, 1, 2, 3, 4, 5
ABS_GAS, ABS_BRAKE, ABS_HAT0X, ABS_HAT0Y = 9, 10, 16, 17
BTN_SOUTH = 304
BUS_USB, BUS_BLUETOOTH = 0x03, 0x05

BUTTONS: dict[int, str] = {
    304: "a",
    305: "b",
    307: "x",
    308: "y",
    310: "lb",
    311: "rb",
    314: "view",
    315: "menu",
    316: "xbox",
    317: "left_stick",
    318: "right_stick",
}


@dataclass(frozen=True)
class AbsRange:
    minimum: int
    maximum: int


@dataclass(frozen=True)
class DeviceInfo:
    """What discovery and mapping need to know about an input device."""

    name: str
    axes: dict[int, AbsRange]
    keys: frozenset[int]
    uniq: str = ""
    bustype: int = BUS_USB
    path: str = ""

    @property
    def is_gamepad(self) -> bool:
        return bool(self.axes) and BTN_SOUTH in self.keys


class EventSource(Protocol):
    """One input device: its description and its event batches."""

    @property
    def info(self) -> DeviceInfo: ...

    async def read(self) -> list[InputEvent]:
        """The next batch of events; ``OSError`` (ENODEV) once the device is gone."""
        ...

    def close(self) -> None: ...


Discover = Callable[[], Sequence[EventSource]]


@dataclass(frozen=True)
class Profile:
    """Which axis codes carry which control for one driver."""

    name: str
    left_x: int = ABS_X
    left_y: int = ABS_Y
    right_x: int = ABS_RX
    right_y: int = ABS_RY
    left_trigger: int = ABS_Z
    right_trigger: int = ABS_RZ


PROFILES: dict[str, Profile] = {
    "xpadneo": Profile("xpadneo"),
    "xpad": Profile("xpad"),
    "bluetooth": Profile(
        "bluetooth", right_x=ABS_Z, right_y=ABS_RZ, left_trigger=ABS_BRAKE, right_trigger=ABS_GAS
    ),
}


def choose_profile(info: DeviceInfo, configured: str = "auto") -> Profile:
    """The configured profile, or the one the capabilities reveal."""
    if configured != "auto":
        return PROFILES[configured]
    if ABS_GAS in info.axes and ABS_BRAKE in info.axes:
        return PROFILES["bluetooth"]
    if info.bustype == BUS_BLUETOOTH:
        return PROFILES["xpadneo"]
    return PROFILES["xpad"]


def matches(info: DeviceInfo, config: GamepadConfig) -> bool:
    if not info.is_gamepad:
        return False
    if config.name and config.name.lower() not in info.name.lower():
        return False
    return not (config.uniq and config.uniq.lower() != info.uniq.lower())


@dataclass(frozen=True)
class GamepadState:
    """Sticks −1..1 (right and up positive), triggers 0..1, held buttons by name."""

    connected: bool
    stamp: float
    name: str = ""
    profile: str = ""
    left_x: float = 0.0
    left_y: float = 0.0
    right_x: float = 0.0
    right_y: float = 0.0
    left_trigger: float = 0.0
    right_trigger: float = 0.0
    dpad_x: int = 0
    dpad_y: int = 0
    buttons: frozenset[str] = field(default_factory=frozenset)

    def pressed(self, button: str) -> bool:
        return self.connected and button in self.buttons


def _stick(value: int, r: AbsRange, dead_zone: float) -> float:
    half = (r.maximum - r.minimum) / 2.0
    if half <= 0:
        return 0.0
    x = (value - (r.maximum + r.minimum) / 2.0) / half
    x = max(-1.0, min(1.0, x))
    if abs(x) <= dead_zone:
        return 0.0
    return (abs(x) - dead_zone) / (1.0 - dead_zone) * (1.0 if x > 0 else -1.0)


def _trigger(value: int, r: AbsRange) -> float:
    span = r.maximum - r.minimum
    return 0.0 if span <= 0 else max(0.0, min(1.0, (value - r.minimum) / span))


class GamepadMapper:
    """Folds raw events into a :class:`GamepadState`; pure, so recorded sequences test it."""

    def __init__(self, info: DeviceInfo, profile: Profile, dead_zone: float = 0.08) -> None:
        self.info = info
        self.profile = profile
        self.dead_zone = dead_zone
        self._raw: dict[int, int] = {}
        for code, r in info.axes.items():
            self._raw[code] = (r.minimum + r.maximum) // 2 if code in self._sticks() else r.minimum
        self._raw[ABS_HAT0X] = self._raw[ABS_HAT0Y] = 0
        self._buttons: set[str] = set()
        self._dropping = False
        self.events = 0

    def _sticks(self) -> set[int]:
        p = self.profile
        return {p.left_x, p.left_y, p.right_x, p.right_y}

    def handle(self, event: InputEvent) -> bool:
        """Take one event; ``True`` when a report is complete (publish the state)."""
        etype, code, value = event
        self.events += 1
        if etype == EV_SYN:
            if code == SYN_DROPPED:
                # The kernel lost events: what is held is unknown, so release everything.
                self._dropping = True
                self._buttons.clear()
                return False
            if code == SYN_REPORT:
                if self._dropping:
                    self._dropping = False
                return True
            return False
        if self._dropping:
            return False
        if etype == EV_KEY and code in BUTTONS:
            if value:
                self._buttons.add(BUTTONS[code])
            else:
                self._buttons.discard(BUTTONS[code])
        elif etype == EV_ABS:
            self._raw[code] = value
        return False

    def _axis(self, code: int) -> float:
        r = self.info.axes.get(code)
        return 0.0 if r is None else _stick(self._raw.get(code, 0), r, self.dead_zone)

    def _trig(self, code: int) -> float:
        r = self.info.axes.get(code)
        return 0.0 if r is None else _trigger(self._raw.get(code, r.minimum), r)

    def state(self, stamp: float) -> GamepadState:
        p = self.profile
        return GamepadState(
            connected=True,
            stamp=stamp,
            name=self.info.name,
            profile=p.name,
            left_x=self._axis(p.left_x),
            left_y=-self._axis(p.left_y),
            right_x=self._axis(p.right_x),
            right_y=-self._axis(p.right_y),
            left_trigger=self._trig(p.left_trigger),
            right_trigger=self._trig(p.right_trigger),
            dpad_x=max(-1, min(1, self._raw.get(ABS_HAT0X, 0))),
            dpad_y=-max(-1, min(1, self._raw.get(ABS_HAT0Y, 0))),
            buttons=frozenset(self._buttons),
        )


# --- sources ------------------------------------------------------------------------------


def xbox_info(profile: str = "xpadneo", name: str = "Xbox Wireless Controller") -> DeviceInfo:
    """The capabilities an Xbox pad shows under each driver (simulator, tests)."""
    stick = AbsRange(-32768, 32767)
    hat = AbsRange(-1, 1)
    keys = frozenset(BUTTONS)
    if profile == "bluetooth":
        axes = {
            ABS_X: AbsRange(0, 65535),
            ABS_Y: AbsRange(0, 65535),
            ABS_Z: AbsRange(0, 65535),
            ABS_RZ: AbsRange(0, 65535),
            ABS_GAS: AbsRange(0, 1023),
            ABS_BRAKE: AbsRange(0, 1023),
            ABS_HAT0X: hat,
            ABS_HAT0Y: hat,
        }
        return DeviceInfo(name, axes, keys, "aa:bb:cc:dd:ee:ff", BUS_BLUETOOTH)
    axes = {
        ABS_X: stick,
        ABS_Y: stick,
        ABS_RX: stick,
        ABS_RY: stick,
        ABS_Z: AbsRange(0, 1023),
        ABS_RZ: AbsRange(0, 1023),
        ABS_HAT0X: hat,
        ABS_HAT0Y: hat,
    }
    bus = BUS_BLUETOOTH if profile == "xpadneo" else BUS_USB
    return DeviceInfo(name, axes, keys, "aa:bb:cc:dd:ee:ff" if bus == BUS_BLUETOOTH else "", bus)


class ScriptedSource:
    """An in-memory device: push events (and a removal) from tests or the simulator."""

    def __init__(self, info: DeviceInfo) -> None:
        self._info = info
        self._queue: asyncio.Queue[list[InputEvent] | None] = asyncio.Queue()
        self.gone = False

    @property
    def info(self) -> DeviceInfo:
        return self._info

    def push(self, *events: InputEvent, report: bool = True) -> None:
        """Queue events as one batch; ``report`` appends the SYN_REPORT the kernel sends."""
        batch = list(events) + ([(EV_SYN, SYN_REPORT, 0)] if report else [])
        self._queue.put_nowait(batch)

    def disconnect(self) -> None:
        self.gone = True
        self._queue.put_nowait(None)

    async def read(self) -> list[InputEvent]:
        if self.gone and self._queue.empty():
            raise OSError(errno.ENODEV, "No such device")
        batch = await self._queue.get()
        if batch is None:
            raise OSError(errno.ENODEV, "No such device")
        return batch

    def close(self) -> None:
        self.gone = True


_EVENT = struct.Struct("llHHi")


class FdSource:
    """Reads ``struct input_event`` records from a file descriptor with the event loop.

    Used for real evdev nodes and, in tests, for a pipe. Avoids ``async_read_loop``, which
    ``close()`` does not wake and which can hang on EOF.
    """

    def __init__(self, fd: int, info: DeviceInfo) -> None:
        self._fd = fd
        self._info = info
        self._partial = b""
        os.set_blocking(fd, False)

    @property
    def info(self) -> DeviceInfo:
        return self._info

    async def read(self) -> list[InputEvent]:
        loop = asyncio.get_running_loop()
        while True:
            try:
                data = os.read(self._fd, _EVENT.size * 64)
            except BlockingIOError:
                await self._readable(loop)
                continue
            if not data:
                raise OSError(errno.ENODEV, "device closed")
            data = self._partial + data
            whole = len(data) - len(data) % _EVENT.size
            self._partial = data[whole:]
            return [(t, c, v) for _, _, t, c, v in _EVENT.iter_unpack(data[:whole])]

    async def _readable(self, loop: asyncio.AbstractEventLoop) -> None:
        ready: asyncio.Future[None] = loop.create_future()

        def wake() -> None:
            if not ready.done():
                ready.set_result(None)

        loop.add_reader(self._fd, wake)
        try:
            await ready
        finally:
            loop.remove_reader(self._fd)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self._fd)


def evdev_sources() -> list[EventSource]:
    """Every gamepad-like evdev device readable now (none where there is no /dev/input)."""
    try:
        import evdev
    except ImportError:
        return []
    found: list[EventSource] = []
    for path in evdev.list_devices():
        try:
            dev = evdev.InputDevice(path)
        except OSError:
            continue
        caps: dict[int, list[Any]] = dev.capabilities(absinfo=True)
        axes = {int(c): AbsRange(int(a.min), int(a.max)) for c, a in caps.get(EV_ABS, [])}
        info = DeviceInfo(
            dev.name, axes, frozenset(caps.get(EV_KEY, [])), dev.uniq or "", dev.info.bustype, path
        )
        if not info.is_gamepad:
            dev.close()
            continue
        found.append(FdSource(os.dup(dev.fd), info))
        dev.close()
    return found


class Gamepad:
    """Finds the configured pad, publishes its state, and finds it again after removal."""

    def __init__(
        self, config: GamepadConfig, clock: Clock, discover: Discover = evdev_sources
    ) -> None:
        self._config = config
        self._clock = clock
        self._discover = discover
        self.state: Latest[GamepadState] = Latest()
        self.device: DeviceInfo | None = None
        self._task: asyncio.Task[None] | None = None

    @property
    def latest(self) -> GamepadState | None:
        return self.state.value

    @property
    def connected(self) -> bool:
        s = self.state.value
        return s is not None and s.connected

    def find(self) -> EventSource | None:
        """The first matching pad; the others found are closed."""
        chosen: EventSource | None = None
        for src in self._discover():
            if chosen is None and matches(src.info, self._config):
                chosen = src
            else:
                src.close()
        return chosen

    async def start(self) -> None:
        if self._task is None:
            self.state.publish(GamepadState(False, self._clock.now()))
            self._task = asyncio.create_task(self._run(), name="gamepad")

    async def stop(self) -> None:
        task, self._task = self._task, None
        await cancel_and_wait(task)

    async def _run(self) -> None:
        while True:
            src = self.find()
            if src is None:
                await self._clock.sleep(self._config.rescan_interval)
                continue
            try:
                await self._serve(src)
            except OSError as exc:
                log.warning("gamepad %s lost: %s", src.info.name, exc)
            finally:
                src.close()
                self.device = None
                self.state.publish(GamepadState(False, self._clock.now()))

    async def _serve(self, src: EventSource) -> None:
        info = src.info
        profile = choose_profile(info, self._config.profile)
        mapper = GamepadMapper(info, profile, self._config.dead_zone)
        self.device = info
        log.info("gamepad: %s (profile %s)", info.name, profile.name)
        self.state.publish(mapper.state(self._clock.now()))
        while True:
            report = False
            for event in await src.read():
                report = mapper.handle(event) or report
            if report:
                self.state.publish(mapper.state(self._clock.now()))
