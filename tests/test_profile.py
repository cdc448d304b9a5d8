"""Latency measurement: the timed driver, chains timed in turns, the bench's lap chain and
its report."""

from __future__ import annotations

import itertools
import subprocess
import sys

import pytest

from carctl.clock import SteppedClock
from carctl.config import CarConfig, Config
from carctl.messages import DriveRequest, Scan
from carctl.params import LiveParams
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.timing import NULL_PROBE, Probe, TimedDriver, interleaved_timings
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


class _Logged(_Staged):
    """A staged driver that writes each step's scan stamp, under its name, to a shared log."""

    def __init__(self, name: str, log: list[tuple[str, float]]) -> None:
        super().__init__()
        self.name = name
        self._log = log

    def step(self, scan: Scan, params: LiveParams, state: VehicleEstimate) -> DriveRequest:
        self._log.append((self.name, scan.stamp))
        return super().step(scan, params, state)


def test_chains_take_turns_and_each_sees_time_pass_across_its_rounds() -> None:
    log: list[tuple[str, float]] = []
    scan = g.cast(g.corridor())
    chains = {name: (_Logged(name, log), scan, LiveParams()) for name in ("a", "b")}
    out = interleaved_timings(chains, n=6, rounds=3, warmup=1)
    # The warm-up steps first, then two steps of a, two of b, three times over.
    assert [name for name, _ in log] == ["a", "b"] + ["a", "a", "b", "b"] * 3
    for name in ("a", "b"):
        stamps = [stamp for who, stamp in log[2:] if who == name]
        assert stamps == pytest.approx([scan.stamp + 0.025 * (k + 1) for k in range(6)])
        summary = out[name]
        assert summary["n"] == 6
        rounds = summary["p99_rounds"]
        assert isinstance(rounds, list) and len(rounds) == 3
        assert set(summary["stages"]) == {"first", "second"}  # type: ignore[arg-type]
    for driver, _, _ in chains.values():
        assert driver.probe is NULL_PROBE  # every probe given back
        assert driver.resets == 1  # type: ignore[attr-defined]


class _Slowing(_Staged):
    """Takes 1 ms a step on its first three scans, then 5 ms, on a stepped clock."""

    def __init__(self, clock: SteppedClock) -> None:
        super().__init__()
        self._clock = clock
        self.steps = 0

    def step(self, scan: Scan, params: LiveParams, state: VehicleEstimate) -> DriveRequest:
        self.steps += 1
        self._clock.advance(0.001 if self.steps <= 3 else 0.005)
        return super().step(scan, params, state)


def test_the_p99_of_each_round_shows_a_slow_round_the_pooled_p99_spreads_over() -> None:
    clock = SteppedClock()
    timed = TimedDriver(_Slowing(clock), clock=clock.now)
    scan = g.cast(g.corridor())
    for _ in range(6):
        timed.step(scan, LiveParams(), VehicleEstimate(speed=1.0))
    out = timed.summary(rounds=2)
    assert out["p99_rounds"] == pytest.approx([1.0, 5.0])
    assert out["p50"] == pytest.approx(3.0)
    assert "p99_rounds" not in timed.summary()  # one round: the pooled figure says it all


def test_the_report_shows_the_spread_of_the_rounds_p99() -> None:
    from carctl.bench import format_report

    report = {
        "latency_ms": {
            "wf5_avoid": {
                "p50": 1.1,
                "p99": 2.2,
                "p99_rounds": [1.5, 3.25, 2.0],
                "stages": {"walls": {"p50": 0.25, "p99": 0.5}},
            },
            "wf2": {"p50": 0.08, "p99": 0.16, "stages": {}},
        },
        "lidar_scans_per_s_by_track": {"seed-racetrack": 5500.0},
        "closed_loop": {"wf5": {"realtime_factor": 25.0}},
    }
    lines = format_report(report).splitlines()
    avoid = next(line for line in lines if line.strip().startswith("wf5_avoid"))
    assert avoid.split() == ["wf5_avoid", "1.100", "2.200", "1.50–3.25", "(3)"]
    assert next(line for line in lines if "wf2" in line).split() == ["wf2", "0.080", "0.160"]
    assert any(line.split() == ["walls", "0.250", "0.500"] for line in lines)


def test_the_report_shows_what_the_racing_layer_adds() -> None:
    from carctl.bench import format_report

    racing = {"p50": 1.5, "p99": 3.0, "added_p50": 0.25, "added_p99": 0.5, "n": 10}
    report = {
        "latency_ms": {"wf5_racing_lap": racing},
        "lidar_scans_per_s_by_track": {},
        "closed_loop": {},
    }
    lines = format_report(report).splitlines()
    added = next(line for line in lines if "added by the racing layer" in line)
    assert added.split()[-2:] == ["0.250", "0.500"]


def test_peak_rss_is_the_commands_own_not_the_callers() -> None:
    from carctl.bench import peak_rss_mb

    ballast = bytearray(300 * 1024 * 1024)  # this process holds 300 MB more...
    for i in range(0, len(ballast), 4096):
        ballast[i] = 1
    grow = "import sys; b = bytearray(64 * 1024 * 1024); b[::4096] = b'x' * len(b[::4096])"
    peak = peak_rss_mb([sys.executable, "-c", grow])
    assert 64.0 <= peak < 150.0  # ...yet the command's 64 MB and its interpreter are measured
    del ballast


def test_peak_rss_fails_with_its_command() -> None:
    from carctl.bench import peak_rss_mb

    with pytest.raises(subprocess.CalledProcessError):
        peak_rss_mb([sys.executable, "-c", "raise SystemExit(3)"])
