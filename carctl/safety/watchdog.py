"""Watchdogs over the inputs: stale or lost LiDAR and VESC, VESC fault codes.

Before a device has delivered anything it is *not ready* (the car waits, nothing is
latched); once it has, losing it is a *fault*. Stale inputs are judged by their age on the
clock, never by an exception, so a silent link is caught as fast as a closed one.
"""

from __future__ import annotations

from dataclasses import dataclass

from carctl.config import SafetyConfig
from carctl.hw.vesc import VescState
from carctl.messages import Scan


@dataclass(frozen=True)
class InputCheck:
    faults: list[str]
    waiting: list[str]


def check_inputs(
    scan: Scan | None,
    vesc: VescState | None,
    vesc_connected: bool,
    config: SafetyConfig,
    now: float,
) -> InputCheck:
    faults: list[str] = []
    waiting: list[str] = []
    if scan is None:
        waiting.append("waiting for the LiDAR")
    else:
        age = now - scan.stamp
        if age > config.scan_max_age:
            faults.append(f"LiDAR scan {age * 1000:.0f} ms old")
    if vesc is None:
        waiting.append("waiting for the VESC")
    elif not vesc_connected:
        faults.append("VESC not connected")
    else:
        age = now - vesc.stamp
        if age > config.vesc_max_age:
            faults.append(f"VESC state {age * 1000:.0f} ms old")
        elif vesc.fault != 0:
            faults.append(f"VESC fault {vesc.fault_name}")
    return InputCheck(faults, waiting)
