from __future__ import annotations

import math

import numpy as np
import pytest

from carctl.sim.collision import SegmentGrid, rectangle_hits
from carctl.sim.laptimer import LapTimer
from carctl.sim.track import Gate


def test_rectangle_hits_segments() -> None:
    wall = np.array([[-5.0, 0.2, 5.0, 0.2]])  # a wall 0.2 m to the left of the origin
    assert not rectangle_hits(wall, 0.0, 0.0, 0.0, 0.275, 0.15)
    assert rectangle_hits(wall, 0.0, 0.06, 0.0, 0.275, 0.15)
    # Turned 90 degrees the car's long side reaches 0.275 m: it touches.
    assert rectangle_hits(wall, 0.0, 0.0, math.pi / 2, 0.275, 0.15)
    # A segment fully inside the footprint counts too.
    assert rectangle_hits(np.array([[0.0, 0.0, 0.1, 0.0]]), 0.0, 0.0, 0.3, 0.275, 0.15)
    assert not rectangle_hits(np.zeros((0, 4)), 0.0, 0.0, 0.0, 0.275, 0.15)


def test_grid_returns_nearby_segments_only() -> None:
    segs = np.array([[0.0, 0.0, 1.0, 0.0], [50.0, 50.0, 51.0, 50.0]])
    grid = SegmentGrid(segs)
    assert len(grid.near(0.5, 0.1)) == 1
    assert len(grid.near(20.0, 20.0)) == 0


def _square_gates() -> list[Gate]:
    """A 10 x 10 m square driven counter-clockwise; finish on the bottom edge."""

    def gate(x: float, y: float, dx: float, dy: float, s: float) -> Gate:
        nx, ny = -dy, dx
        return Gate((x + nx, y + ny), (x - nx, y - ny), (dx, dy), s)

    return [
        gate(5.0, 0.0, 1.0, 0.0, 0.0),
        gate(10.0, 5.0, 0.0, 1.0, 10.0),
        gate(5.0, 10.0, -1.0, 0.0, 20.0),
        gate(0.0, 5.0, 0.0, -1.0, 30.0),
    ]


def _drive(timer: LapTimer, points: list[tuple[float, float]], t0: float = 0.0) -> float:
    t = t0
    for x, y in points:
        timer.update(x, y, t)
        t += 1.0
    return t


LAP = [
    (2.0, 0.0),
    (8.0, 0.0),
    (10.0, 2.0),
    (10.0, 8.0),
    (8.0, 10.0),
    (2.0, 10.0),
    (0.0, 8.0),
    (0.0, 2.0),
]


def test_lap_counts_after_all_checkpoints_with_interpolated_time() -> None:
    timer = LapTimer(_square_gates())
    t = _drive(timer, LAP)  # first crossing of the finish starts the clock (at t = 0.5)
    assert timer.laps == []
    _drive(timer, LAP[:2], t)  # crosses the finish again at t = 8.5
    assert timer.laps == [pytest.approx(8.0)]


def test_reverse_lap_never_counts() -> None:
    timer = LapTimer(_square_gates())
    back = list(reversed(LAP))
    t = _drive(timer, back)
    t = _drive(timer, back, t)
    _drive(timer, back, t)
    assert timer.laps == []


def test_skipped_checkpoint_does_not_count_but_next_clean_lap_does() -> None:
    timer = LapTimer(_square_gates())
    # Start, then cut straight across to the left edge, skipping checkpoints 1 and 2.
    t = _drive(timer, [(2.0, 0.0), (8.0, 0.0), (8.0, 3.0), (0.0, 3.0), (0.0, 2.0)])
    t = _drive(timer, [(2.0, 0.0), (8.0, 0.0)], t)  # crossing the finish after the shortcut
    assert timer.laps == []
    t = _drive(timer, LAP[2:] + LAP[:2], t)
    assert len(timer.laps) == 1


def test_backing_over_the_finish_restarts_nothing_counted() -> None:
    timer = LapTimer(_square_gates())
    _drive(timer, [(4.0, 0.0), (6.0, 0.0), (4.0, 0.0), (6.0, 0.0)])
    assert timer.laps == []
