"""Mapping lap details: what a loop closure in a corridor claims, how the pose graph takes
it, and the odometry scale the mapper learns from the scans."""

from __future__ import annotations

import math

import numpy as np

from carctl.pipeline.race import se2
from carctl.pipeline.race.mapper import (
    CLOSURE_LOOSE,
    CLOSURE_SIGMA,
    DEGENERATE,
    Mapper,
    closure_info,
    pinned_share,
    span_edges,
)
from carctl.pipeline.race.posegraph import Edge, corridor_info, cost, optimise
from carctl.pipeline.race.scanmatch import CloudReference, align, scan_normals

Segments = list[tuple[tuple[float, float], tuple[float, float]]]

CORRIDOR: Segments = [((-60.0, -1.5), (60.0, -1.5)), ((-60.0, 1.5), (60.0, 1.5))]
ROOM: Segments = [
    ((-4.0, -3.0), (6.0, -3.0)),
    ((6.0, -3.0), (6.0, 3.0)),
    ((6.0, 3.0), (-4.0, 3.0)),
    ((-4.0, 3.0), (-4.0, -3.0)),
    # A 0.4 m pillar breaks the room's symmetry.
    ((2.8, 1.3), (3.2, 1.3)),
    ((3.2, 1.3), (3.2, 1.7)),
    ((3.2, 1.7), (2.8, 1.7)),
    ((2.8, 1.7), (2.8, 1.3)),
]


def cast(pose: np.ndarray, walls: Segments, max_range: float = 10.0) -> np.ndarray:
    """Sensor-frame returns of 270 beams over 270° from ``pose`` (ray-segment hits)."""
    a = np.linspace(-0.75 * math.pi, 0.75 * math.pi, 270)
    d = np.column_stack((np.cos(pose[2] + a), np.sin(pose[2] + a)))
    best = np.full(len(a), np.inf)
    for (x0, y0), (x1, y1) in walls:
        e = np.array([x1 - x0, y1 - y0])
        w = np.array([x0 - pose[0], y0 - pose[1]])
        den = d[:, 0] * (-e[1]) - d[:, 1] * (-e[0])
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (w[0] * (-e[1]) - w[1] * (-e[0])) / den
            u = (d[:, 0] * w[1] - d[:, 1] * w[0]) / den
        hit = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
        best = np.where(hit & (t < best), t, best)
    ok = best <= max_range
    r = best[ok]
    return np.column_stack((r * np.cos(a[ok]), r * np.sin(a[ok])))


def reference(points: np.ndarray) -> CloudReference:
    normals, ok = scan_normals(points)
    return CloudReference(points[ok], normals[ok])


def test_a_corridor_match_pins_the_way_across_and_not_the_way_along() -> None:
    here = se2.pose(0.0, 0.2, 0.0)
    corridor = align(cast(here, CORRIDOR), reference(cast(se2.pose(0, 0, 0), CORRIDOR)), here)
    room = align(cast(here, ROOM), reference(cast(se2.pose(0, 0, 0), ROOM)), here)
    assert pinned_share(corridor) < 0.01 < DEGENERATE <= pinned_share(room)
    # The closure in a corridor (first node turned 90°: "along" is its frame's −y) claims
    # the offset across it and the heading, and only CLOSURE_LOOSE along it.
    cov = np.linalg.inv(closure_info(corridor, se2.pose(0.0, 0.0, math.pi / 2)))
    assert math.isclose(math.sqrt(cov[1, 1]), CLOSURE_LOOSE, rel_tol=0.01)
    assert math.isclose(math.sqrt(cov[0, 0]), CLOSURE_SIGMA[0], rel_tol=0.01)
    assert math.isclose(math.sqrt(cov[2, 2]), CLOSURE_SIGMA[1], rel_tol=0.01)
    firm = np.linalg.inv(closure_info(room, se2.pose(0.0, 0.0, 0.0)))
    assert np.allclose(np.sqrt(np.diag(firm)), [CLOSURE_SIGMA[0]] * 2 + [CLOSURE_SIGMA[1]])


def oval_poses(n_straight: int = 60, n_bend: int = 30, step: float = 0.3) -> np.ndarray:
    """Node poses round an oval: a straight along +x from the origin, a half circle, back."""
    r = n_bend * step / math.pi
    out = [se2.pose(k * step, 0.0, 0.0) for k in range(n_straight)]
    x_end = n_straight * step
    for k in range(n_bend):
        a = k * math.pi / n_bend
        out.append(se2.pose(x_end + r * math.sin(a), r - r * math.cos(a), a))
    for k in range(n_straight):
        out.append(se2.pose(x_end - k * step, 2 * r, math.pi))
    for k in range(n_bend):
        a = math.pi + k * math.pi / n_bend
        out.append(se2.pose(r * math.sin(a), r - r * math.cos(a), se2.wrap(a)))
    return np.array(out)


def test_a_closure_loose_along_the_start_straight_does_not_bend_the_lap() -> None:
    # Exact node edges; the closure, matched on the start straight, is 0.4 m off along it.
    truth = oval_poses()
    n = len(truth)
    edges = [Edge(k - 1, k, se2.between(truth[k - 1], truth[k])) for k in range(1, n)]
    wrong = se2.between(truth[0], truth[n - 1]) + np.array([0.4, 0.0, 0.0])
    firm = [*edges, Edge(0, n - 1, wrong)]
    along_x = corridor_info(np.array([1.0, 0.0]), 2.0, 0.02, 0.005)
    loose = [*edges, Edge(0, n - 1, wrong, info=along_x)]
    err_firm = np.hypot(*(optimise(truth, firm)[:, :2] - truth[:, :2]).T).max()
    err_loose = np.hypot(*(optimise(truth, loose)[:, :2] - truth[:, :2]).T).max()
    assert err_firm > 0.15  # the made-up 0.4 m is spread over the lap
    assert err_loose < 0.02


def test_the_graph_weighs_an_edge_by_its_information_matrix() -> None:
    rng = np.random.default_rng(4)
    truth = oval_poses(20, 10)
    n = len(truth)
    info = np.array([[400.0, 120.0, 10.0], [120.0, 900.0, -30.0], [10.0, -30.0, 4e4]])
    edges = [
        Edge(k - 1, k, se2.between(truth[k - 1], truth[k]) + rng.normal(0, [0.02, 0.02, 0.004]))
        for k in range(1, n)
    ]
    edges.append(Edge(0, n - 1, se2.between(truth[0], truth[n - 1]), info=info))
    guess = truth + rng.normal(0, [0.05, 0.05, 0.01], truth.shape)
    guess[0] = truth[0]
    fixed = optimise(guess, edges)
    # The closure's residual costs rᵀ Λ r, written out here.
    last = fixed[n - 1]
    r = se2.between(fixed[0], last) - edges[-1].z
    r[:2] = se2.between(fixed[0], last)[:2] - edges[-1].z[:2]
    r[2] = se2.wrap(float(last[2] - fixed[0][2] - edges[-1].z[2]))
    plain = cost(fixed, edges[:-1]) + float(r @ info @ r)
    assert math.isclose(cost(fixed, edges), plain, rel_tol=1e-9)
    # The optimum: a small step of any node in any direction costs more.
    base = cost(fixed, edges)
    for k in (5, n // 2, n - 1):
        for axis in range(3):
            for sign in (-1.0, 1.0):
                moved = fixed.copy()
                moved[k, axis] += sign * 1e-4
                assert cost(moved, edges) >= base


def test_the_mapper_learns_an_odometry_that_reads_5_percent_long() -> None:
    # A 1.6 m circle in the room (whose walls pin the pose every way), odometry 5 % long.
    centre, radius, step = np.array([1.0, 0.0]), 1.6, 0.05
    n = int(2 * math.pi * radius / step) * 2
    truth = []
    for k in range(n):
        a = k * step / radius
        x, y = centre + radius * np.array([math.sin(a), -math.cos(a)])
        truth.append(se2.pose(x, y, se2.wrap(a)))
    mapper = Mapper(pose=truth[0].copy())
    for k in range(n):
        motion = se2.between(truth[k - 1], truth[k]) * 1.05 if k else np.zeros(3)
        mapper.step(cast(truth[k], ROOM), motion, 0.025 * k)
    assert math.isclose(mapper.scale, 1 / 1.05, rel_tol=0.01)
    err = float(np.hypot(*(mapper.pose[:2] - truth[-1][:2])))
    assert err < 0.05


def test_span_edges_pin_the_heading_in_a_corridor_and_leave_the_way_along_free() -> None:
    truth = np.array([se2.pose(0.3 * k, 0.0, 0.0) for k in range(30)])
    scans = [cast(p, CORRIDOR) for p in truth]
    tracked = truth + np.array([0.0, 0.0, 0.002]) * np.arange(30)[:, None]  # heading drift
    edges = span_edges(tracked, scans)
    assert edges and {e.j - e.i for e in edges} <= {3, 8, 20}
    for e in edges:
        true = se2.between(truth[e.i], truth[e.j])
        assert abs(e.z[1] - true[1]) < 0.01 and abs(se2.wrap(e.z[2] - true[2])) < 0.002
        assert e.info is not None
        cov = np.linalg.inv(e.info)
        assert math.sqrt(cov[0, 0]) > 5.0 * math.sqrt(cov[1, 1])  # along ≫ across
