"""Race tracks: walls, centerline, start pose, start/finish line and checkpoints.

Two formats load: wall polylines (``inner``/``outer`` JSON, the seed's track) and
f1tenth/TUMFTM centerline CSVs with right/left widths, whose walls are the centerline
offset along its normals, with the loops that offsetting makes inside tight curves cut out.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from carctl.errors import UsageError
from carctl.messages import FloatArray
from carctl.sim import geometry as geo
from carctl.sim.collision import ClearanceField, SegmentGrid

BUILTIN_TRACKS = {"seed": "seed-racetrack.json", "seed-racetrack": "seed-racetrack.json"}
SAMPLE_SPACING = 0.05  # m, resolution of the internal centerline
N_CHECKPOINTS = 8
WALL_SPACING = 0.2  # m, vertex spacing of walls generated from a centerline
WALL_TOLERANCE = 0.005  # m, how far a simplified wall may deviate from the offset line
START_BEFORE_LINE = 1.0  # m: the car starts this far before the start/finish line


class TrackError(UsageError):
    """A track file is missing or malformed."""


@dataclass(frozen=True)
class Pose:
    x: float
    y: float
    yaw: float


@dataclass(frozen=True)
class Gate:
    """A line across the track; crossing it in ``direction`` counts as passing it."""

    p1: tuple[float, float]
    p2: tuple[float, float]
    direction: tuple[float, float]
    s: float


@dataclass(frozen=True)
class Track:
    """A closed track, driven in the order of ``centerline``."""

    name: str
    centerline: FloatArray  # evenly sampled, closed (last point not repeated)
    left_wall: FloatArray
    right_wall: FloatArray
    width_left: FloatArray  # per centerline sample, m
    width_right: FloatArray
    source: str = ""
    license: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    # Derived data is computed once per track (cached on the instance, which is frozen):
    # fast mode asks for it every simulated second, and a batch of runs shares it.
    @cached_property
    def length(self) -> float:
        return geo.loop_length(self.centerline)

    @property
    def width(self) -> FloatArray:
        out: FloatArray = self.width_left + self.width_right
        return out

    @cached_property
    def wall_segments(self) -> FloatArray:
        segs = np.vstack(
            (geo.polyline_segments(self.left_wall), geo.polyline_segments(self.right_wall))
        )
        segs.flags.writeable = False
        return segs

    @cached_property
    def wall_grid(self) -> SegmentGrid:
        """The walls bucketed for the footprint's exact test."""
        return SegmentGrid(self.wall_segments)

    @cached_property
    def wall_clearance(self) -> ClearanceField:
        """Lower bounds of the distance to the walls (tiles built as the car gets there)."""
        return ClearanceField(self.wall_segments)

    @cached_property
    def tangents(self) -> FloatArray:
        """Unit tangents of the centerline."""
        t = geo.tangents(self.centerline)
        t.flags.writeable = False
        return t

    @property
    def s(self) -> FloatArray:
        return geo.arc_length(self.centerline)

    def point_at(self, s: float) -> tuple[FloatArray, FloatArray]:
        """Centerline point and unit tangent at arc length ``s`` (wraps around)."""
        n = len(self.centerline)
        i = round((s % self.length) / self.length * n) % n
        return self.centerline[i], self.tangents[i].copy()

    def start_pose(self) -> Pose:
        p, t = self.point_at(-START_BEFORE_LINE)
        return Pose(float(p[0]), float(p[1]), math.atan2(float(t[1]), float(t[0])))

    def gates(self, n_checkpoints: int = N_CHECKPOINTS) -> list[Gate]:
        """Start/finish line (index 0) then ``n_checkpoints`` checkpoints in driving order."""
        tang = self.tangents
        n = len(self.centerline)
        out = []
        for k in range(n_checkpoints + 1):
            i = (k * n) // (n_checkpoints + 1)
            c, t = self.centerline[i], tang[i]
            normal = np.array([-t[1], t[0]])
            a = c + normal * (self.width_left[i] + 0.3)
            b = c - normal * (self.width_right[i] + 0.3)
            out.append(
                Gate(
                    (float(a[0]), float(a[1])),
                    (float(b[0]), float(b[1])),
                    (float(t[0]), float(t[1])),
                    float(i * self.length / n),
                )
            )
        return out

    def progress(self, x: float, y: float) -> tuple[float, float]:
        """Arc length of the nearest centerline sample and the signed lateral offset."""
        d = self.centerline - np.array([x, y])
        i = int(np.argmin(np.einsum("ij,ij->i", d, d)))
        t = self.tangents[i]
        lateral = float(-d[i, 0] * -t[1] + -d[i, 1] * t[0])
        return float(i * self.length / len(self.centerline)), lateral


def _as_points(value: Any, source: str, key: str) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TrackError(source, key, "expected a list of [x, y] points") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise TrackError(source, key, "expected a list of [x, y] points")
    if len(arr) < 4:
        raise TrackError(source, key, f"needs at least 4 points, got {len(arr)}")
    if not np.isfinite(arr).all():
        raise TrackError(source, key, "contains non-finite coordinates")
    return geo.close_loop(arr)


def _widths_to_walls(
    center: FloatArray, left: FloatArray, right: FloatArray
) -> tuple[FloatArray, FloatArray]:
    wl = geo.NearestPolyline(left).distance(center)
    wr = geo.NearestPolyline(right).distance(center)
    return wl, wr


def _recentre(
    center: FloatArray, left: FloatArray, right: FloatArray, rounds: int = 4
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Move a hand-drawn centerline to the true middle between the walls.

    The seed's path hugs the inner wall in places (0.43 m / 0.94 m); a "centerline" limit
    and the physics oracle must use the middle of the track.
    """
    near_l, near_r = geo.NearestPolyline(left), geo.NearestPolyline(right)
    for _ in range(rounds):
        wl, wr = near_l.distance(center), near_r.distance(center)
        tang = geo.tangents(center)
        normal = np.column_stack((-tang[:, 1], tang[:, 0]))
        shifted = center + normal * (0.5 * (wl - wr))[:, None]
        center = geo.resample_loop(geo.smooth_loop(shifted, 4.0), SAMPLE_SPACING)
    return center, near_l.distance(center), near_r.distance(center)


def _offset_wall(
    center: FloatArray, widths: FloatArray, side: float, near: geo.NearestPolyline
) -> FloatArray:
    """Offset a dense closed centerline by ``widths`` to the left (+1) or right (-1).

    Inside a curve tighter than the width, plain offsetting folds the wall into a loop;
    points that lie closer to the centerline than their offset were pulled across the
    centre of curvature and are dropped, which cuts the fold out.
    """
    tang = geo.tangents(center)
    normal = np.column_stack((-tang[:, 1], tang[:, 0])) * side
    wall = center + normal * widths[:, None]
    keep = near.distance(wall) >= widths * 0.97
    if keep.sum() < 4:
        raise ValueError("track too narrow to build walls")
    return geo.simplify(wall[keep], WALL_TOLERANCE)


def _from_walls(data: dict[str, Any], source: str, name: str) -> Track:
    left = _as_points(data.get("inner"), source, "inner")
    right = _as_points(data.get("outer"), source, "outer")
    if "centerline" in data:
        raw_center = _as_points(data["centerline"], source, "centerline")
    else:
        raise TrackError(source, "centerline", "missing (needed for driving order and gates)")
    center = geo.resample_loop(raw_center, SAMPLE_SPACING)
    wl, wr = _widths_to_walls(center, left, right)
    # ``inner`` is documented as the wall on the car's left; verify instead of trusting.
    tang = geo.tangents(center)
    probe = center[0] + np.array([-tang[0, 1], tang[0, 0]]) * 0.5 * (wl[0] + wr[0])
    d_left = geo.point_segment_distance(probe[None], geo.polyline_segments(left))[0]
    d_right = geo.point_segment_distance(probe[None], geo.polyline_segments(right))[0]
    if d_right < d_left:
        left, right, wl, wr = right, left, wr, wl
    center, wl, wr = _recentre(center, left, right)
    return Track(
        name=str(data.get("name", name)),
        centerline=center,
        left_wall=left,
        right_wall=right,
        width_left=wl,
        width_right=wr,
        source=str(data.get("source", "")),
        license=str(data.get("license", "")),
        extra={k: v for k, v in data.items() if k not in {"inner", "outer", "centerline"}},
    )


def track_from_csv_text(text: str, source: str, name: str) -> Track:
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = [p.strip() for p in line.replace(";", ",").split(",")]
        if len(parts) < 4:
            raise TrackError(
                source, f"line {lineno}", "expected x_m, y_m, w_tr_right_m, w_tr_left_m"
            )
        try:
            rows.append([float(p) for p in parts[:4]])
        except ValueError:
            raise TrackError(source, f"line {lineno}", "non-numeric value") from None
    if len(rows) < 4:
        raise TrackError(source, "", f"needs at least 4 centerline rows, got {len(rows)}")
    arr = np.asarray(rows)
    if not np.isfinite(arr).all() or (arr[:, 2:] <= 0).any():
        raise TrackError(source, "", "widths must be positive and all values finite")
    raw = geo.close_loop(arr[:, :2])
    raw_w = arr[: len(raw), 2:]
    return track_from_centerline(raw, raw_w[:, 1], raw_w[:, 0], name, source)


def track_from_centerline(
    raw: FloatArray, width_left: FloatArray, width_right: FloatArray, name: str, source: str
) -> Track:
    """A track from a closed centre line and the free width to each side of each of its
    points (a centreline CSV's rows, or a race map's corridor)."""
    center = geo.resample_loop(raw, SAMPLE_SPACING)
    # Interpolate widths along arc length onto the dense samples.
    s_raw = geo.arc_length(raw)
    total = geo.loop_length(raw)
    s_new = geo.arc_length(center) * total / geo.loop_length(center)
    xs = np.concatenate((s_raw, [total]))
    wr = np.interp(s_new, xs, np.concatenate((width_right, width_right[:1])))
    wl = np.interp(s_new, xs, np.concatenate((width_left, width_left[:1])))
    # Walls from a smoothed, coarser centerline: the source's 0.4 m polygon would give
    # kinked walls, and the ray caster's cost grows with the number of wall segments.
    step = round(WALL_SPACING / SAMPLE_SPACING)
    coarse = geo.smooth_loop(center, 2.0)[::step]
    near = geo.NearestPolyline(center)
    try:
        left = _offset_wall(coarse, wl[::step], +1.0, near)
        right = _offset_wall(coarse, wr[::step], -1.0, near)
    except ValueError as exc:
        raise TrackError(source, "", str(exc)) from None
    wl2, wr2 = _widths_to_walls(center, left, right)
    return Track(
        name=name,
        centerline=center,
        left_wall=left,
        right_wall=right,
        width_left=wl2,
        width_right=wr2,
        source=source,
    )


def load_track(spec: str | Path | None) -> Track:
    """Load a built-in track by name, or a ``.json`` wall file / ``.csv`` centerline file."""
    if spec is None or str(spec) in BUILTIN_TRACKS:
        fname = BUILTIN_TRACKS[str(spec) if spec is not None else "seed"]
        text = resources.files("carctl.sim").joinpath("data", fname).read_text("utf-8")
        return _from_walls(json.loads(text), f"builtin:{fname}", Path(fname).stem)
    path = Path(spec)
    source = str(path)
    if not path.exists():
        known = ", ".join(sorted(BUILTIN_TRACKS))
        raise TrackError(source, "", f"no such file (built-in tracks: {known})")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TrackError(source, "", f"cannot read: {exc}") from None
    name = path.stem.removesuffix("_centerline")
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise TrackError(source, "", f"not valid JSON: {exc}") from None
        if not isinstance(data, dict):
            raise TrackError(source, "", "expected a JSON object with inner/outer/centerline")
        return _from_walls(data, source, name)
    if path.suffix.lower() in {".csv", ".txt"}:
        return track_from_csv_text(text, source, name)
    raise TrackError(source, "", "unknown track format (expected .json walls or .csv centerline)")
