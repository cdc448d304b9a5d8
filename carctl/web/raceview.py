"""The HUD's race view: the race driver's map and raceline, its pose, and a lap table.

The map (wall points) and the raceline with its planned speeds go to a client once per
change of either, thinned to a bounded size and serialised once however many watch; the
pose, the localisation's inliers and the phase ride in every telemetry row. The lap table
is kept here, on the server, so a phone that connects late sees the laps already driven:
per lap the time, its delta to the best, the nearest return the LiDAR saw (the closest the
car came to a wall) and the largest and mean lateral error to the raceline, sampled at the
feed's rate (every ``[web] feed_interval``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from carctl.messages import DriveRequest, FloatArray, Scan

MAX_WALL_POINTS = 3000
MAX_LINE_POINTS = 1500
"""A map message stays under about 60 kB: every n-th wall point and raceline point."""

MAX_LAPS = 50
"""Laps the table keeps (the newest)."""


class RaceMapLike(Protocol):
    def wall_points(self) -> FloatArray: ...


class RacelineLike(Protocol):
    @property
    def path(self) -> FloatArray: ...

    @property
    def v(self) -> FloatArray: ...


@runtime_checkable
class RacePlanSource(Protocol):
    """What the race driver shows (``carctl.pipeline.race.driver.RaceDriver``): its map
    and raceline, None until the mapping lap has built them."""

    @property
    def race_map(self) -> RaceMapLike | None: ...

    @property
    def raceline(self) -> RacelineLike | None: ...


def _every(points: FloatArray, limit: int) -> FloatArray:
    step = max(1, math.ceil(len(points) / limit))
    return points[::step]


def race_map_message(race_map: RaceMapLike | None, line: RacelineLike | None) -> dict[str, Any]:
    """Walls as ``[x, y]`` and the raceline as ``[x, y, v]`` in cm and cm/s, bounded."""
    walls: list[list[int]] = []
    if race_map is not None:
        pts = _every(np.asarray(race_map.wall_points(), dtype=np.float64), MAX_WALL_POINTS)
        walls = np.round(pts[:, :2] * 100.0).astype(int).tolist()
    path: list[list[int]] = []
    v_max = 0.0
    if line is not None:
        xyv = np.column_stack((line.path[:, :2], line.v))
        xyv = _every(xyv, MAX_LINE_POINTS)
        path = np.round(xyv * 100.0).astype(int).tolist()
        v_max = round(float(np.max(line.v)), 2) if len(line.v) else 0.0
    return {"type": "racemap", "walls": walls, "line": path, "v_max": v_max}


def race_debug(request: DriveRequest | None) -> dict[str, Any]:
    """The race driver's debug of a request, or {} for any other driver."""
    if request is None:
        return {}
    race = request.debug.get("race")
    return race if isinstance(race, dict) else {}


def race_cells(race: dict[str, Any]) -> dict[str, Any]:
    """The telemetry cells of the race view: phase, pose, confidence, line tracking."""
    if not race:
        return {}
    cells: dict[str, Any] = {"Race.phase": str(race.get("phase", ""))}
    pose = race.get("pose")
    if isinstance(pose, list) and len(pose) == 3:
        cells["Race.x"], cells["Race.y"], cells["Race.yaw"] = (float(v) for v in pose)
    for key in ("inliers", "lateral_error", "raceline_index", "nodes"):
        value = race.get(key)
        if isinstance(value, int | float) and not isinstance(value, bool):
            cells[f"Race.{key}"] = value
    return cells


def nearest_return(scan: Scan | None) -> float:
    """m to the nearest valid return of a scan (inf when none)."""
    if scan is None:
        return math.inf
    r = np.asarray(scan.ranges)
    ok = np.isfinite(r) & (r > 0.0)
    return float(r[ok].min()) if ok.any() else math.inf


@dataclass
class _LapStats:
    min_wall: float = math.inf
    max_error: float = 0.0
    sum_error: float = 0.0
    samples: int = 0

    def add(self, wall: float, error: float | None) -> None:
        self.min_wall = min(self.min_wall, wall)
        if error is not None:
            self.max_error = max(self.max_error, abs(error))
            self.sum_error += abs(error)
            self.samples += 1


def _r(value: float, digits: int = 3) -> float | None:
    return round(value, digits) if math.isfinite(value) else None


@dataclass
class RaceLapTable:
    """Per-lap figures from the feed's samples; a lap closes when the row's ``Lap`` grows."""

    laps: list[dict[str, Any]] = field(default_factory=list)
    version: int = 0
    _lap: int = 0
    _current: _LapStats = field(default_factory=_LapStats)

    def update(self, row: dict[str, Any], race: dict[str, Any], scan: Scan | None) -> None:
        lap = row.get("Lap")
        if isinstance(lap, int) and not isinstance(lap, bool):
            if lap < self._lap:  # a new run
                self.laps.clear()
                self._current = _LapStats()
                self._lap = lap
                self.version += 1
            elif lap > self._lap:
                self._close(lap, row.get("LapTime"))
        error = race.get("lateral_error")
        err = (
            float(error)
            if isinstance(error, int | float) and race.get("phase") == "racing"
            else None
        )
        self._current.add(nearest_return(scan), err)

    def _close(self, lap: int, lap_time: Any) -> None:
        s = self._current
        t = float(lap_time) if isinstance(lap_time, int | float) else math.nan
        self.laps.append(
            {
                "lap": lap,
                "time": _r(t),
                "min_wall": _r(s.min_wall),
                "max_error": _r(s.max_error) if s.samples else None,
                "mean_error": _r(s.sum_error / s.samples) if s.samples else None,
            }
        )
        del self.laps[:-MAX_LAPS]
        best = min((x["time"] for x in self.laps if x["time"] is not None), default=None)
        for x in self.laps:
            x["delta"] = (
                _r(x["time"] - best) if best is not None and x["time"] is not None else None
            )
        self._lap = lap
        self._current = _LapStats()
        self.version += 1

    def message(self) -> dict[str, Any]:
        return {"type": "racelaps", "laps": list(self.laps)}
