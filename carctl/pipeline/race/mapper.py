"""Mapping lap: scan matching on top of odometry, nodes every 0.3 m, loop closure by matching.

Between nodes the LiDAR's pose moves by odometry alone. At each node the scan is matched
(point-to-line) against the points of the last few nodes, which corrects the odometry's
scale and heading errors; the match is an edge of the pose graph. Once the car has gone a
lap's worth and is near where it started, its scan is matched against the first nodes'
points from the tracked pose (scan matching keeps the lap's drift to decimetres): a
confident match with a plausible correction is the loop-closing edge.
Nothing from the simulator's lap line is used. The nodes, their scans and the edges are
what :func:`carctl.pipeline.race.build.build_map` turns into the map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from carctl.messages import FloatArray
from carctl.pipeline.race import se2
from carctl.pipeline.race.posegraph import Edge, corridor_info
from carctl.pipeline.race.scanmatch import CloudReference, Match, align, scan_normals

LOOP_GATES = (1.0, 0.6, 0.4, 0.25, 0.15, 0.1, 0.1, 0.1)
"""m: pairing gates of the loop-closing match, whose prior has a lap's drift."""


SCALE_GATES = (0.15, 0.1, 0.1, 0.1)
"""m: pairing gates of the match that measures the odometry's scale (from a node match)."""

CLOSURE_SIGMA = (0.02, 0.005)
"""m and rad: how well a loop-closing match pins the directions its scan constrains."""

CLOSURE_LOOSE = 0.3
"""m: the loop closure's sigma along a direction its scan leaves free (a straight): loose
enough that the graph spreads less of a made-up correction over the lap, firm enough that
no seam opens on the start straight. Spielberg, 3 laps: at 2 m (seed 0) and 1 m (seed 1)
the race tripped the e-stop at the first bend every lap; at 0.3 m neither seed tripped
(walls 10.5 / 27.5 cm RMS; a firm closure: 11.3 / 38 cm). Budapest 0 keeps 22 cm at 0.3 m
against 10.7 cm at 1 m: the right value is a closure in a bend, not this compromise."""

DEGENERATE = 0.15
"""A match whose weakest position direction has less than this share of its position
information (:func:`pinned_share`) does not pin that direction: the way along a corridor, where the
match only finds its prior again (0.27 m off on Spielberg, 0.58 m on Budapest)."""

SPAN_EDGES = (3, 8, 20)
SPAN_SIGMA = 0.05
"""Nodes this many apart are matched scan to scan when the map is built (the node edges
only join neighbours, whose small heading errors add up over a lap); each such edge
weighs what its match pins (its information over ``SPAN_SIGMA``², in m)."""


def pinned_share(m: Match) -> float:
    """The weakest position direction's share of the match's position information: 0 in a
    straight corridor, up to 0.5 where the walls face every way."""
    vals = np.linalg.eigvalsh(m.info[:2, :2])
    total = float(vals.sum())
    return float(vals[0]) / total if total > 0.0 else 0.0


def closure_info(m: Match, frame: FloatArray) -> FloatArray:
    """Information of the loop-closing edge in the first node's frame: firm across and in
    heading, loose along the direction the scan does not pin."""
    _, vecs = np.linalg.eigh(m.info[:2, :2])
    sxy, sth = CLOSURE_SIGMA
    if pinned_share(m) >= DEGENERATE:
        return np.diag([1 / sxy**2, 1 / sxy**2, 1 / sth**2])
    c, s = math.cos(frame[2]), math.sin(frame[2])
    weak = vecs[:, 0]
    along = np.array([c * weak[0] + s * weak[1], -s * weak[0] + c * weak[1]])
    return corridor_info(along, CLOSURE_LOOSE, sxy, sth)


def span_edges(poses: FloatArray, points: list[FloatArray]) -> list[Edge]:
    """Edges between nodes ``SPAN_EDGES`` apart, each the match of one node's scan on the
    other's from their tracked relative pose; a doubtful match adds none."""
    refs = []
    for pts in points:
        nrm, ok = scan_normals(pts)
        refs.append(CloudReference(pts[ok], nrm[ok]))
    out: list[Edge] = []
    floor = np.diag([1e-2, 1e-2, 1e-1])  # keeps a match that pins nothing invertible
    for span in SPAN_EDGES:
        for i in range(len(poses) - span):
            j = i + span
            prior = se2.between(poses[i], poses[j])
            m = align(points[j], refs[i], prior, prior_weight=0.01)
            if m.inliers < 0.5 or m.rms > 0.03 or math.hypot(*(m.pose[:2] - prior[:2])) > 0.3:
                continue
            out.append(Edge(i, j, m.pose, info=m.info / SPAN_SIGMA**2 + floor))
    return out


@dataclass(frozen=True)
class MapperConfig:
    node_spacing: float = 0.3  # m travelled between nodes
    node_turn: float = 0.15  # rad turned between nodes
    local_nodes: int = 6  # recent nodes the scan is matched against
    start_nodes: int = 12  # first nodes the loop closure matches against
    min_loop: float = 20.0  # m travelled before a loop closure is tried
    near_start: float = 3.0  # m from the first node where it is tried
    attempt_every: int = 4  # scans between two attempts
    min_inliers: float = 0.5  # of a node match, else the odometry stands
    loop_inliers: float = 0.8  # of the loop-closing match
    loop_rms: float = 0.04  # m
    max_drift_share: float = 0.03  # of the distance travelled: a larger loop error is a mismatch
    scale_share: float = 0.1  # a node match pinned this well (pinned_share) measures the scale
    scale_prior: float = 1.0  # m of odometry the scale estimate starts with at scale_start
    scale_start: float = 1.0  # the odometry's scale before any scan has measured it
    scale_bounds: tuple[float, float] = (0.8, 1.25)  # of the odometry's scale estimate
    # Within this of 1 the estimate is noise (± 0.1 % on a calibrated car) and the odometry
    # stands: it scales the turns too, and 0.1 % of a lap's turning is 0.6° of heading.
    scale_deadband: float = 0.01


@dataclass
class Node:
    pose: FloatArray  # LiDAR pose in the mapping frame, as tracked (before correction)
    points: FloatArray  # sensor frame
    normals: FloatArray  # sensor frame
    has_normal: np.ndarray
    stamp: float


@dataclass
class Mapper:
    """Incremental mapping in the frame of the first scan (the LiDAR at the origin)."""

    config: MapperConfig = field(default_factory=MapperConfig)
    pose: FloatArray = field(default_factory=lambda: se2.pose(0.0, 0.0, 0.0))
    nodes: list[Node] = field(default_factory=list)
    edges: list[Edge] = field(default_factory=list)
    travelled: float = 0.0
    closed_at: int = -1  # index of the node that closed the loop, -1 while open
    last_match: Match | None = None
    _local: CloudReference | None = None
    _start: CloudReference | None = None
    _since_node: float = 0.0
    _turn_since_node: float = 0.0
    _scans: int = 0
    _cooldown: int = 0
    _matched: float = 0.0  # m between well-pinned node matches, by the matches
    _odometry: float = 0.0  # m between the same nodes, by the raw odometry

    @property
    def scale(self) -> float:
        """Wheel odometry's distance → the scan matches' distance, estimated where the
        scans pin the pose in every direction (bends): a tyre worn smaller or a wrong ERPM
        gain reads long or short on every straight, where the scans cannot tell."""
        cfg = self.config
        prior = cfg.scale_prior
        est = (self._matched + prior * cfg.scale_start) / (self._odometry + prior)
        if abs(est - 1.0) < cfg.scale_deadband:
            return 1.0
        return min(max(est, cfg.scale_bounds[0]), cfg.scale_bounds[1])

    @property
    def closed(self) -> bool:
        return self.closed_at >= 0

    def step(self, points: FloatArray, motion: FloatArray, stamp: float) -> None:
        """One scan (sensor-frame points) after the LiDAR moved by ``motion`` (odometry)."""
        self._scans += 1
        motion = motion * self.scale  # on the bicycle, distance and turn both go with speed
        self.pose = se2.compose(self.pose, motion)
        self.travelled += float(math.hypot(motion[0], motion[1]))
        self._since_node += float(math.hypot(motion[0], motion[1]))
        self._turn_since_node += abs(float(motion[2]))
        cfg = self.config
        if not self.nodes:
            self._add_node(points, stamp, None)
            return
        near = (
            not self.closed
            and self._start is not None
            and self.travelled >= cfg.min_loop
            and math.hypot(*(self.pose[:2] - self.nodes[0].pose[:2])) <= cfg.near_start
        )
        due = self._since_node >= cfg.node_spacing or self._turn_since_node >= cfg.node_turn
        if not due and not (near and self._cooldown <= 0):
            self._cooldown -= 1
            return
        if self._local is not None:
            m = align(points, self._local, self.pose, prior_weight=0.1, heading_weight=0.01)
            self.last_match = m
            if m.inliers >= cfg.min_inliers and math.hypot(*(m.pose[:2] - self.pose[:2])) < 0.5:
                self._measure_scale(m, points)
                self.pose = m.pose
        self._add_node(points, stamp, len(self.nodes) - 1)
        if self._start is None and len(self.nodes) == cfg.start_nodes:
            self._start = CloudReference(*self._cloud_with_normals(range(cfg.start_nodes)))
        if near and self._cooldown <= 0:
            self._try_loop(points)
        self._cooldown -= 1

    def _measure_scale(self, m: Match, points: FloatArray) -> None:
        """Compare the distance from the last node by the scans with the odometry's, where
        the scans pin it: matched again without the pull toward the odometry's guess."""
        if not self.nodes or self._local is None or pinned_share(m) < self.config.scale_share:
            return
        free = align(points, self._local, m.pose, gates=SCALE_GATES)
        if free.inliers < self.config.min_inliers:
            return
        last = self.nodes[-1].pose
        by_odometry = float(math.hypot(*se2.between(last, self.pose)[:2])) / self.scale
        by_scans = float(math.hypot(*se2.between(last, free.pose)[:2]))
        if by_odometry > 0.05:
            self._odometry += by_odometry
            self._matched += by_scans

    def _add_node(self, points: FloatArray, stamp: float, prev: int | None) -> None:
        normals, ok = scan_normals(points)
        self.nodes.append(Node(self.pose.copy(), points, normals, ok, stamp))
        if prev is not None:
            z = se2.between(self.nodes[prev].pose, self.pose)
            good = (
                self.last_match is not None and self.last_match.inliers >= self.config.min_inliers
            )
            self.edges.append(
                Edge(prev, len(self.nodes) - 1, z, 0.02 if good else 0.1, 0.005 if good else 0.03)
            )
        self._since_node = self._turn_since_node = 0.0
        recent = range(max(0, len(self.nodes) - self.config.local_nodes), len(self.nodes))
        pts, nrm = self._cloud_with_normals(recent)
        self._local = CloudReference(pts, nrm)

    def _cloud(self, which: range) -> FloatArray:
        return self._cloud_with_normals(which)[0]

    def _cloud_with_normals(self, which: range) -> tuple[FloatArray, FloatArray]:
        pts, nrm = [], []
        for k in which:
            n = self.nodes[k]
            ok = n.has_normal
            pts.append(se2.transform(n.pose, n.points[ok]))
            c, s = math.cos(n.pose[2]), math.sin(n.pose[2])
            rot = np.array([[c, s], [-s, c]])
            nrm.append(n.normals[ok] @ rot)
        return np.vstack(pts), np.vstack(nrm)

    def _try_loop(self, points: FloatArray) -> None:
        """Search the first nodes' map for this scan (whose node was just added)."""
        cfg = self.config
        self._cooldown = cfg.attempt_every
        if self._start is None:
            return
        m = align(points, self._start, self.pose, gates=LOOP_GATES, prior_weight=0.01)
        drift = math.hypot(*(m.pose[:2] - self.pose[:2]))
        plausible = cfg.max_drift_share * self.travelled + 0.3
        if m.inliers < cfg.loop_inliers or m.rms > cfg.loop_rms or drift > plausible:
            return
        last = len(self.nodes) - 1
        z = se2.between(self.nodes[0].pose, m.pose)
        self.edges.append(Edge(0, last, z, info=closure_info(m, self.nodes[0].pose)))
        self.closed_at = last

    def snapshot(self) -> MapSnapshot:
        """What the map is built from, copied so mapping may go on while it is built."""
        k = self.closed_at if self.closed else len(self.nodes) - 1
        nodes = self.nodes[: k + 1]
        return MapSnapshot(
            poses=np.array([n.pose for n in nodes]),
            points=[n.points for n in nodes],
            edges=[e for e in self.edges if e.i <= k and e.j <= k],
        )


@dataclass(frozen=True)
class MapSnapshot:
    """Nodes (tracked poses and their scans) and edges up to the loop closure."""

    poses: FloatArray
    points: list[FloatArray]
    edges: list[Edge]
