"""Latency measurement: the timed driver and the bench's lap chain."""

from __future__ import annotations

import itertools

import pytest

from carctl.config import CarConfig, Config
from carctl.messages import DriveRequest, Scan
from carctl.params import LiveParams
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.profile import NULL_PROBE, Probe, TimedDriver
from tests import scangen as g


class _Staged:
    """A driver with two stages, marked as the real ones are."""

    name = "staged"

    def __init__(self) -> None:
        self.probe: Probe = NULL_PROBE
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def step(self, scan: Scan, params: LiveParams, state: VehicleEstimate) -> DriveRequest:
        self.probe.mark("first")
        self.probe.mark("second")
        return DriveRequest(state.speed, 0.0, scan.stamp)


def test_a_timed_driver_times_each_step_and_its_stages_and_passes_everything_on() -> None:
    ticks = itertools.count(0.0, 0.001)  # every clock reading 1 ms after the one before
    inner = _Staged()
    timed = TimedDriver(inner, clock=lambda: next(ticks))
    assert timed.name == "staged"
    scan = g.cast(g.corridor())
    for k in range(3):
        request = timed.step(scan, LiveParams(), VehicleEstimate(speed=float(k)))
        assert request.speed == float(k)
    timed.reset()
    assert inner.resets == 1
    assert inner.probe is not NULL_PROBE
    timed.detach()
    assert inner.probe is NULL_PROBE  # the driver races on unprobed again
    out = timed.summary()
    assert out["n"] == 3
    # Each step reads the clock at its start, the probe's start, two marks and its end.
    assert out["p50"] == pytest.approx(4.0) and out["p99"] == pytest.approx(4.0)
    stages = out["stages"]
    assert isinstance(stages, dict) and set(stages) == {"first", "second"}
    assert stages["first"]["p50"] == pytest.approx(1.0)  # from the probe's start
    assert stages["second"]["p50"] == pytest.approx(1.0)


def test_a_timed_driver_without_steps_reports_none() -> None:
    out = TimedDriver(_Staged()).summary()
    assert out["n"] == 0 and out["stages"] == {} and "p99" not in out


def test_the_lap_chain_times_every_scan_of_a_lap_with_boxes_per_stage() -> None:
    from carctl.bench import lap_latency

    out = lap_latency(Config(car=CarConfig()), 1)
    assert out["laps"] == 1 and out["crashes"] == 0
    n = out["n"]
    assert isinstance(n, int) and n > 500  # a lap of the seed track is ~20 s at 40 Hz
    stages = out["stages"]
    assert isinstance(stages, dict)
    assert {"points", "voxels", "clusters", "walls", "avoidance", "speed"} <= set(stages)
