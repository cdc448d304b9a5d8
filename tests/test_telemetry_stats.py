"""The seed's 28 telemetry columns, column by column, on runs with known values."""

from __future__ import annotations

import math
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from carctl.telemetry import COLUMNS, SEED_COLUMNS, TelemetryFrame, TelemetryRow, TelemetryStats
from carctl.telemetry.windows import WindowExtreme, WindowMean

DT = 0.05
# The seed's real-car logs, shipped with their licence (tests/data/telemetry/README.md).
SAMPLES = Path(__file__).parent / "data" / "telemetry"


def frame(
    t: float, speed: float, *, max_speed: float = 5.0, steering: float = 0.0
) -> TelemetryFrame:
    return TelemetryFrame(time=t, speed=speed, max_speed=max_speed, steering=steering, erpm=0.0)


def test_row_has_the_seed_columns_then_carctls_in_order() -> None:
    assert len(SEED_COLUMNS) == 28
    assert len(fields(TelemetryRow)) == len(COLUMNS) == 39
    row = TelemetryStats().update(frame(3.0, 1.0))
    assert list(row.as_dict()) == list(COLUMNS)
    assert row.cells() == tuple(row.as_dict().values())


def test_constant_acceleration_every_column() -> None:
    a, t0, limit, n = 2.0, 100.0, math.radians(25.0), 250
    stats = TelemetryStats(length=20, smooth=5, max_steering_angle=limit, rpm_per_mps=1000.0)
    steer = [0.3 * math.sin(2 * math.pi * i * DT / 2.0) for i in range(n)]
    rows = [
        stats.update(frame(t0 + i * DT, a * i * DT, max_speed=6.0, steering=steer[i]))
        for i in range(n)
    ]
    for i, r in enumerate(rows):
        v = a * i * DT
        speeds = [a * k * DT for k in range(i + 1)]
        assert r.datapoint == i
        assert (r.average_time, r.average_smooth) == (20, 5)
        assert r.time == pytest.approx(i * DT)
        assert r.time_delta == pytest.approx(DT if i else 0.0)
        assert r.speed == pytest.approx(v)
        assert r.speed_delta == pytest.approx(a * DT if i else 0.0)
        assert r.speed_average == pytest.approx(np.mean(speeds))
        assert r.speed_average_time == pytest.approx(np.mean(speeds[-20:]))
        assert r.speed_max == pytest.approx(v)
        assert r.speed_max_time == pytest.approx(v)
        assert (r.maxspeed, r.maxspeed_delta, r.maxspeed_average) == (6.0, 0.0, 6.0)
        assert r.angle == pytest.approx(math.degrees(steer[i]))
        expected_angle_delta = math.degrees(steer[i] - steer[i - 1]) if i else 0.0
        assert r.angle_delta == pytest.approx(expected_angle_delta, abs=1e-9)
        accel = a if i else 0.0
        assert r.acceleration == pytest.approx(accel)
        assert r.acceleration_smooth == pytest.approx(accel)
        assert r.acceleration_delta == pytest.approx(0.0, abs=1e-9)
        assert r.acceleration_min == pytest.approx(accel)
        assert r.acceleration_max == pytest.approx(accel)
        assert r.acceleration_min_time == pytest.approx(accel)
        assert r.acceleration_max_time == pytest.approx(accel)
        assert r.distance == pytest.approx(a * DT * DT * i * (i + 1) / 2)
        assert r.distance_delta == pytest.approx(v * DT if i else 0.0)
        assert r.turn == pytest.approx(max(-1.0, min(1.0, steer[i] / limit)))
        assert r.turn_delta == pytest.approx(r.turn - rows[i - 1].turn if i else 0.0)
        assert r.rpm == pytest.approx(v * 1000.0)


def test_constant_speed() -> None:
    stats = TelemetryStats()
    rows = [stats.update(frame(i * DT, 3.0, max_speed=4.0)) for i in range(400)]
    last = rows[-1]
    assert last.speed_average == last.speed_average_time == last.speed_max == 3.0
    assert last.acceleration == last.acceleration_min == last.acceleration_max == 0.0
    assert last.distance == pytest.approx(3.0 * 399 * DT)
    assert last.maxspeed_average == 4.0
    assert last.turn == last.angle == 0.0


def test_windows_forget_after_length_but_run_extremes_remember() -> None:
    """Accelerate, cruise, brake: the …Time columns follow the window; MinTime < MaxTime."""
    stats = TelemetryStats(length=10, smooth=3)
    speeds = [0.5 * i for i in range(11)] + [5.0] * 20 + [5.0 - 1.0 * i for i in range(1, 6)]
    rows = [stats.update(frame(i * DT, s)) for i, s in enumerate(speeds)]
    cruise_end = rows[30]
    assert cruise_end.speed_max == 5.0 and cruise_end.speed_max_time == 5.0
    assert cruise_end.acceleration_max == pytest.approx(10.0)  # 0.5 m/s per 0.05 s
    assert cruise_end.acceleration_max_time == pytest.approx(0.0)  # the climb left the window
    braking = rows[-1]
    assert braking.acceleration_min == pytest.approx(-20.0)
    # The seed swapped these two; carctl's MinTime is the minimum, MaxTime the maximum.
    assert braking.acceleration_min_time == pytest.approx(-20.0)
    assert braking.acceleration_max_time == pytest.approx(0.0)
    assert braking.acceleration_min_time <= braking.acceleration_max_time
    assert braking.acceleration_smooth == pytest.approx(-20.0)
    assert braking.speed_max_time == 5.0 and braking.speed_max == 5.0


def test_random_run_matches_a_brute_force_reference() -> None:
    rng = np.random.default_rng(8)
    n, length, smooth = 300, 17, 4
    t = np.cumsum(rng.uniform(0.03, 0.07, n)) + 5.0
    v = np.abs(np.cumsum(rng.normal(0.0, 0.2, n)))
    stats = TelemetryStats(length=length, smooth=smooth)
    rows = [stats.update(frame(float(t[i]), float(v[i]))) for i in range(n)]
    acc = np.diff(v) / np.diff(t)
    for i in range(1, n):
        r = rows[i]
        hist = acc[:i]
        assert r.speed_average_time == pytest.approx(v[max(0, i - length + 1) : i + 1].mean())
        assert r.speed_max_time == pytest.approx(v[max(0, i - length + 1) : i + 1].max())
        assert r.acceleration == pytest.approx(acc[i - 1])
        assert r.acceleration_smooth == pytest.approx(hist[-smooth:].mean())
        assert r.acceleration_min_time == pytest.approx(hist[-length:].min())
        assert r.acceleration_max_time == pytest.approx(hist[-length:].max())
        assert r.acceleration_min == pytest.approx(hist.min())
        assert r.acceleration_max == pytest.approx(hist.max())
        assert r.distance == pytest.approx(float(np.sum(v[1 : i + 1] * np.diff(t[: i + 1]))))


def test_repeated_time_holds_acceleration() -> None:
    stats = TelemetryStats()
    stats.update(frame(0.0, 0.0))
    before = stats.update(frame(DT, 0.1))
    again = stats.update(frame(DT, 0.1))
    assert again.time_delta == 0.0 and again.distance_delta == 0.0
    assert again.acceleration == before.acceleration == pytest.approx(2.0)
    assert again.acceleration_delta == 0.0


def test_carctl_columns_pass_through() -> None:
    f = TelemetryFrame(
        time=1.0, speed=2.0, max_speed=3.0, steering=0.1, erpm=6930.0, drive_mode="AUTONOMOUS",
        safety="ok", v_in=12.1, speed_measured=1.9, lap=2, lap_time=19.02, sim_x=1.0,
        sim_y=-2.0, sim_heading=0.5, sim_speed=1.95,
    )  # fmt: skip
    d = TelemetryStats().update(f).as_dict()
    assert [d[c] for c in COLUMNS[28:]] == [
        "AUTONOMOUS", "ok", 12.1, 6930.0, 1.9, 2, 19.02, 1.0, -2.0, 0.5, 1.95,
    ]  # fmt: skip
    empty = TelemetryStats().update(frame(0.0, 0.0)).as_dict()
    assert empty["VIn"] is None and empty["SimX"] is None and empty["LapTime"] is None


def test_rejects_empty_windows() -> None:
    with pytest.raises(ValueError):
        TelemetryStats(length=0)
    with pytest.raises(ValueError):
        TelemetryStats(smooth=0)


@given(
    st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=1, max_size=200),
    st.integers(1, 12),
)
def test_window_helpers_match_brute_force(values: list[float], size: int) -> None:
    mean, lo, hi = WindowMean(size), WindowExtreme(size, minimum=True), WindowExtreme(size)
    for i, x in enumerate(values):
        window = values[max(0, i - size + 1) : i + 1]
        assert mean.push(x) == pytest.approx(sum(window) / len(window), abs=1e-9)
        assert lo.push(x) == min(window)
        assert hi.push(x) == max(window)


def test_per_sample_columns_reproduce_the_seeds_logs() -> None:
    """Fed the seed's logged inputs, the per-sample columns come out as the seed logged them."""
    path = SAMPLES / "latex-data-WF5-500-real.dat"
    data = np.genfromtxt(path, names=True)
    # The seed's swap that carctl fixes: its "MinTime" column holds the window's maximum.
    assert (data["accelerationmintime"] >= data["accelerationmaxtime"]).all()
    stats = TelemetryStats()
    rows = [
        stats.update(
            frame(float(d["time"]), float(d["speed"]), max_speed=float(d["maxspeed"]),
                  steering=math.radians(float(d["angle"])))
        )
        for d in data
    ]  # fmt: skip
    for r, d in list(zip(rows, data, strict=True))[2:]:
        assert r.time_delta == pytest.approx(d["timedelta"], rel=1e-4, abs=1e-6)
        assert r.speed_delta == pytest.approx(d["speeddelta"], rel=1e-3, abs=1e-4)
        assert r.maxspeed_delta == pytest.approx(d["maxspeeddelta"], rel=1e-3, abs=1e-4)
        assert r.angle_delta == pytest.approx(d["angledelta"], rel=1e-3, abs=1e-3)
        assert r.acceleration == pytest.approx(d["acceleration"], rel=1e-3, abs=1e-3)
        assert r.acceleration_delta == pytest.approx(d["accelerationdelta"], rel=1e-3, abs=2e-3)
        assert r.distance_delta == pytest.approx(d["distancedelta"], rel=1e-3, abs=1e-5)
