"""A recording as the identification needs it: commands, wheel speeds, scans, car constants.

Everything is checked here, before any fitting: a file that is not a recording, one made
before every tick's command was recorded, one without VESC states or scans, one whose car
barely moved — each is refused with the reason (``SysidError``, exit 2), and nothing is
written.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from carctl.config import CarConfig
from carctl.errors import UsageError
from carctl.messages import FloatArray, Scan
from carctl.record.reader import read_recording
from carctl.record.schemas import unnum

MIN_MOVING = 8.0  # s with the wheels turning faster than MOVING that a fit needs at least
MOVING = 0.3  # m/s


class SysidError(UsageError):
    """This input cannot be identified from; the reason says why."""


@dataclass(frozen=True)
class DriveLog:
    """One recording's signals as arrays on the recording's clock (s)."""

    source: Path
    car: CarConfig  # the constants the car drove with (from the recording)
    scans: list[Scan]
    command_t: FloatArray  # each control tick's time
    servo: FloatArray  # servo position sent
    erpm_cmd: FloatArray  # ERPM sent, NaN when braking
    brake_cmd: FloatArray  # brake current sent (A), NaN when driving
    vesc_t: FloatArray  # when each VESC state was measured
    vesc_erpm: FloatArray
    dynamic_friction: float  # what the driver assumed (for the report)
    notes: tuple[str, ...] = ()

    @property
    def scan_t(self) -> FloatArray:
        return np.array([s.stamp for s in self.scans])

    @property
    def duration(self) -> float:
        return float(self.command_t[-1] - self.command_t[0])

    def moving_time(self) -> float:
        """Seconds with the wheels turning faster than walking pace."""
        if len(self.vesc_t) < 2:
            return 0.0
        speed = np.abs(self.vesc_erpm) / self.car.speed_to_erpm_gain
        dt = np.diff(self.vesc_t)
        return float(np.sum(dt[speed[:-1] > MOVING]))


def _car(meta: dict[str, dict[str, str]], fallback: CarConfig, source: str) -> CarConfig:
    text = meta.get("carctl", {}).get("car")
    if text is None:
        return fallback
    try:
        return CarConfig.model_validate(json.loads(text))
    except (json.JSONDecodeError, ValidationError) as exc:
        raise SysidError(source, "metadata car", f"not valid car constants: {exc}") from None


def load_drive(path: Path, fallback_car: CarConfig) -> DriveLog:
    """Read and check one recording; refuse it with the reason if it cannot be fitted."""
    rec = read_recording(path)  # not an MCAP file, empty, unreadable: refused there
    src = str(path)
    notes: list[str] = []
    if rec.problem:
        notes.append(rec.problem)
    if not rec.commands:
        raise SysidError(
            src,
            "/control/command",
            "no motor commands recorded (the recording predates per-tick commands, or the "
            "car never ticked): record the drive again with this version",
        )
    scans = [s.scan for s in rec.steps]
    if len(scans) < 40:
        raise SysidError(src, "/scan", f"only {len(scans)} scans: too short to follow the car")
    vesc_t, vesc_erpm = [], []
    for _, data in rec.vesc:
        try:
            vesc_t.append(unnum(data["stamp"]))
            vesc_erpm.append(unnum(data["erpm"]))
        except (KeyError, ValueError):
            continue
    if len(vesc_t) < 10:
        raise SysidError(src, "/vesc", f"only {len(vesc_t)} VESC states: no wheel speed to fit")
    cmds = rec.commands
    drive = DriveLog(
        source=path,
        car=_car(rec.metadata, fallback_car, src),
        scans=scans,
        command_t=np.array([c.time for c in cmds]),
        servo=np.array([c.servo for c in cmds]),
        erpm_cmd=np.array([math.nan if c.erpm is None else c.erpm for c in cmds]),
        brake_cmd=np.array([math.nan if c.brake is None else c.brake for c in cmds]),
        vesc_t=np.array(vesc_t),
        vesc_erpm=np.array(vesc_erpm),
        dynamic_friction=_friction(rec.snapshot),
        notes=tuple(notes),
    )
    moving = drive.moving_time()
    if moving < MIN_MOVING:
        raise SysidError(
            src,
            "",
            f"the car moved for only {moving:.1f} s (at least {MIN_MOVING:.0f} s of driving "
            "faster than 0.3 m/s are needed); drive the calibration (carctl calibrate)",
        )
    if not np.all(np.isfinite(drive.servo)):
        raise SysidError(src, "/control/command", "non-finite servo positions")
    return drive


def _friction(snapshot: dict[str, object] | None) -> float:
    value = (snapshot or {}).get("general.dynamic_friction", 0.9)
    return float(value) if isinstance(value, int | float) else 0.9
