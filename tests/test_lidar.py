from __future__ import annotations

import math

import numpy as np
import pytest

from carctl.sim.lidar import LidarGeometry, LidarNoise, RayCaster


def _square(half: float) -> np.ndarray:
    c = [(-half, -half), (half, -half), (half, half), (-half, half)]
    return np.array([[*c[i], *c[(i + 1) % 4]] for i in range(4)], dtype=float)


def test_ust10lx_geometry() -> None:
    g = LidarGeometry()
    assert g.n_beams == 1081
    assert g.angle_min == pytest.approx(-3 * math.pi / 4)
    assert g.angle_increment == pytest.approx(math.radians(0.25))


def test_square_room_hand_computed() -> None:
    caster = RayCaster(_square(1.0))
    r = caster.cast(0.0, 0.0, 0.0)
    front = 540  # 0 rad
    assert r[front] == pytest.approx(1.0)
    assert r[front + 180] == pytest.approx(math.sqrt(2.0))  # +45 degrees: the corner
    assert r[front + 360] == pytest.approx(1.0)  # +90 degrees, left wall
    assert r[0] == pytest.approx(math.sqrt(2.0))  # -135 degrees: the rear-right corner
    angle = math.radians(30.0)
    assert r[front + 120] == pytest.approx(1.0 / math.cos(angle))


def test_pose_is_respected() -> None:
    caster = RayCaster(_square(1.0))
    r = caster.cast(0.5, 0.0, math.pi / 2)  # facing +y, 0.5 m from the right wall
    assert r[540] == pytest.approx(1.0)
    assert r[540 - 360] == pytest.approx(0.5)  # -90 degrees looks at x = +1


def _brute_force(segs: np.ndarray, x: float, y: float, yaw: float, g: LidarGeometry) -> np.ndarray:
    out = np.full(g.n_beams, np.inf)
    for k in range(g.n_beams):
        a = yaw + g.angle_min + k * g.angle_increment
        d = np.array([math.cos(a), math.sin(a)])
        for x1, y1, x2, y2 in segs:
            e = np.array([x2 - x1, y2 - y1])
            p = np.array([x1 - x, y1 - y])
            den = d[0] * e[1] - d[1] * e[0]
            if abs(den) < 1e-12:
                continue
            t = (p[0] * e[1] - p[1] * e[0]) / den
            u = (p[0] * d[1] - p[1] * d[0]) / den
            if t > 0 and 0 <= u <= 1:
                out[k] = min(out[k], t)
    out[(out > g.range_max) | (out < g.range_min)] = np.inf
    return out


def test_matches_brute_force_on_random_segments() -> None:
    rng = np.random.default_rng(3)
    g = LidarGeometry()
    segs = rng.uniform(-8, 8, size=(40, 4))
    caster = RayCaster(segs, g)
    for _ in range(3):
        x, y, yaw = rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-math.pi, math.pi)
        fast = caster.cast(x, y, yaw)
        slow = _brute_force(segs, x, y, yaw, g)
        # Beams that graze a segment endpoint may differ; everything else must agree.
        close = np.isclose(fast, slow, atol=1e-9) | (np.isinf(fast) & np.isinf(slow))
        assert close.mean() > 0.995


def test_out_of_range_is_inf_and_empty_world() -> None:
    g = LidarGeometry(range_max=5.0)
    r = RayCaster(_square(10.0), g).cast(0.0, 0.0, 0.0)
    assert np.isinf(r).all()
    assert np.isinf(RayCaster(np.zeros((0, 4))).cast(0.0, 0.0, 0.0)).all()


def test_noise_is_deterministic_under_a_seed() -> None:
    g = LidarGeometry()
    clean = RayCaster(_square(2.0)).cast(0.0, 0.0, 0.0)
    a = LidarNoise(np.random.default_rng(7), 0.01, 0.05).apply(clean, g)
    b = LidarNoise(np.random.default_rng(7), 0.01, 0.05).apply(clean, g)
    np.testing.assert_array_equal(a, b)
    valid = np.isfinite(a)
    assert 0.9 < valid.mean() < 0.99  # about 5 % dropouts
    assert np.std(a[valid] - clean[valid]) == pytest.approx(0.01, rel=0.2)
