"""The Hyper circle fit on exact, noisy, short-arc and degenerate point sets."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from carctl.pipeline.circle import HUGE_RADIUS, Circle, fit_circle


def _arc(cx: float, cy: float, r: float, a0: float, a1: float, n: int = 100) -> np.ndarray:
    t = np.linspace(a0, a1, n)
    return np.column_stack((cx + r * np.cos(t), cy + r * np.sin(t)))


def test_exact_arc_is_recovered() -> None:
    p = _arc(1.0, 2.0, 5.0, 0.0, 1.2)
    c = fit_circle(p[:, 0], p[:, 1])
    assert c.valid
    assert math.isclose(c.cx, 1.0, abs_tol=1e-9)
    assert math.isclose(c.cy, 2.0, abs_tol=1e-9)
    assert math.isclose(c.r, 5.0, rel_tol=1e-9)


def test_noisy_short_arc_has_small_bias() -> None:
    p = _arc(0.0, -4.0, 4.0, 1.2, 1.9, n=300)
    rng = np.random.default_rng(3)
    c = fit_circle(p[:, 0] + rng.normal(0, 0.01, 300), p[:, 1] + rng.normal(0, 0.01, 300))
    assert abs(c.r - 4.0) < 0.15
    assert math.hypot(c.cx, c.cy + 4.0) < 0.15


def test_fewer_than_three_points_is_invalid() -> None:
    c = fit_circle(np.array([0.0, 1.0]), np.array([0.0, 1.0]))
    assert not c.valid


def test_coincident_points_do_not_give_nan() -> None:
    c = fit_circle(np.ones(5), np.ones(5))
    assert not c.valid
    assert all(math.isfinite(v) for v in (c.cx, c.cy, c.r))


def test_collinear_points_give_huge_circle_behind_the_wall() -> None:
    x = np.linspace(0.0, 10.0, 50)
    left = fit_circle(x, np.full_like(x, 0.7))
    right = fit_circle(x, np.full_like(x, -0.7))
    assert left.r == HUGE_RADIUS and right.r == HUGE_RADIUS
    assert left.cy > 0.7 and right.cy < -0.7  # centre on the far side from the car
    assert math.isclose(left.distance(0.0, 0.0), 0.7, abs_tol=5e-3)


def test_closest_point_lies_on_circle_toward_query() -> None:
    c = Circle(0.0, 0.0, 2.0)
    assert c.closest_point(4.0, 0.0) == (2.0, 0.0)
    x, y = c.closest_point(0.0, 0.5)
    assert math.isclose(x, 0.0, abs_tol=1e-12) and math.isclose(y, 2.0)


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-20, 20),
    st.floats(-20, 20),
    st.floats(0.5, 50.0),
    st.floats(0.0, 6.0),
    st.floats(0.3, 3.0),
)
def test_any_arc_is_recovered(cx: float, cy: float, r: float, a0: float, span: float) -> None:
    p = _arc(cx, cy, r, a0, a0 + span, n=60)
    c = fit_circle(p[:, 0], p[:, 1])
    assert c.valid
    assert math.isclose(c.r, r, rel_tol=1e-4)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-30, 30), st.floats(-30, 30)), min_size=0, max_size=40))
def test_never_nan(pts: list[tuple[float, float]]) -> None:
    arr = np.array(pts, dtype=np.float64).reshape(-1, 2)
    c = fit_circle(arr[:, 0], arr[:, 1])
    assert all(math.isfinite(v) for v in (c.cx, c.cy, c.r))
