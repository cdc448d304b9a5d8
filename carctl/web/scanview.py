"""The scan view's data, thinned on the car so a phone keeps up.

A UST-10LX scan has 1081 beams at 40 Hz; a phone redrawing that over Wi-Fi falls behind.
The server keeps every n-th valid point (at most ``max_points``), rounds to centimetres
(the canvas is a few hundred pixels across) and passes the driver's debug overlay along
with only the keys the HUD draws, so the JSON stays small.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from carctl.messages import DriveRequest, Scan
from carctl.pipeline.racing.layer import RacingView
from carctl.pipeline.recognition import Recognition
from carctl.web.racingview import racing_overlay

# The overlay keys of DriveRequest.debug the HUD draws (WF5's, see carctl/pipeline/wf5.py).
POINT_LISTS = ("left_points", "right_points", "upper_points")
CIRCLES = ("left_circle", "right_circle", "upper_circle")
POINTS = ("curve_entry", "predicted", "target")
SCALARS = ("curve", "error", "steering_limit", "speed_limit", "limited_by")
MAX_OVERLAY_POINTS = 120
# The recognition chain (use_voxel): voxels as [x, y, score, cluster, role], thinned to this.
MAX_VOXELS = 300
MAX_OBSTACLES = 20
OBSTACLE_KEYS = ("cx", "cy", "x_min", "x_max", "y_min", "y_max")  # centre and extent, m
# Index = walldetect's ROLE_* value; the HUD's legend and colours follow these names.
ROLE_NAMES = ("noise", "left", "right", "obstacle", "on_wall", "wall_piece", "outside")


def _r(value: float) -> float:
    return round(float(value), 2)


def _point(value: Any) -> list[float] | None:
    if not isinstance(value, list | tuple) or len(value) != 2:
        return None
    x, y = float(value[0]), float(value[1])
    if not (math.isfinite(x) and math.isfinite(y)):
        return None
    return [_r(x), _r(y)]


def _point_list(value: Any) -> list[list[float]]:
    if not isinstance(value, list | tuple):
        return []
    step = max(1, math.ceil(len(value) / MAX_OVERLAY_POINTS))
    out = [_point(p) for p in value[::step]]
    return [p for p in out if p is not None]


def _circle(value: Any) -> dict[str, float] | None:
    if not isinstance(value, dict):
        return None
    try:
        cx, cy, r = float(value["cx"]), float(value["cy"]), float(value["r"])
    except (KeyError, TypeError, ValueError):
        return None
    if not all(math.isfinite(v) for v in (cx, cy, r)):
        return None
    return {"cx": _r(cx), "cy": _r(cy), "r": _r(r)}


def _scalar(value: Any) -> str | float | None:
    if isinstance(value, str):
        return value
    if isinstance(value, int | float) and math.isfinite(float(value)):
        return round(float(value), 4)
    return None


def recognition(rec: Recognition, max_voxels: int = MAX_VOXELS) -> dict[str, Any]:
    """The chain's stage outputs, thinned: voxels (every n-th, cm), obstacles (centre and
    extent), and how many there were, so the HUD can say what it left out."""
    v = rec.voxels
    step = max(1, math.ceil(v.n / max_voxels))
    cols = np.column_stack(
        (
            np.round(v.x[::step], 2),
            np.round(v.y[::step], 2),
            np.round(v.scores[::step], 2),
            rec.clusters.labels[::step],
            rec.detection.roles[::step],
        )
    ).tolist()
    voxels = [[x, y, s, int(c), int(r)] for x, y, s, c, r in cols]
    obstacles = [
        {k: _r(getattr(o, k)) for k in OBSTACLE_KEYS}
        for o in rec.obstacles[:MAX_OBSTACLES]
        if all(math.isfinite(getattr(o, k)) for k in OBSTACLE_KEYS)
    ]
    return {
        "voxel_size": _r(v.size),
        "voxels": voxels,
        "voxel_count": v.n,
        "clusters": rec.clusters.n_clusters,
        "obstacles": obstacles,
        "roles": list(ROLE_NAMES),
    }


def thin_points(scan: Scan, max_points: int) -> list[list[float]]:
    """Every n-th valid return as [x, y] in the car frame, at most ``max_points``."""
    ranges = scan.ranges
    ok = np.isfinite(ranges) & (ranges >= scan.range_min) & (ranges <= scan.range_max)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return []
    step = max(1, math.ceil(idx.size / max_points))
    idx = idx[::step]
    r = ranges[idx]
    a = scan.angles[idx]
    xy = np.round(np.column_stack((r * np.cos(a), r * np.sin(a))), 2)
    return xy.tolist()  # type: ignore[no-any-return]


def overlay(request: DriveRequest | None) -> dict[str, Any]:
    """The driver's reasoning the HUD draws; unknown or malformed keys are left out."""
    if request is None:
        return {}
    debug = request.debug
    out: dict[str, Any] = {}
    for key in POINT_LISTS:
        if key in debug:
            out[key] = _point_list(debug[key])
    for key in CIRCLES:
        if key in debug:
            out[key] = _circle(debug[key])
    for key in POINTS:
        if key in debug:
            out[key] = _point(debug[key])
    for key in SCALARS:
        if key in debug:
            out[key] = _scalar(debug[key])
    rec = debug.get("recognition")
    if isinstance(rec, Recognition):
        out["recognition"] = recognition(rec)
    racing = debug.get("racing")
    if isinstance(racing, RacingView):
        out["racing"] = racing_overlay(racing)
    out["speed"] = _scalar(request.speed)
    out["steering"] = _scalar(request.steering)
    return out


def scan_frame(scan: Scan, request: DriveRequest | None, max_points: int) -> dict[str, Any]:
    """One websocket message of the scan view."""
    return {
        "type": "scan",
        "stamp": round(scan.stamp, 3),
        "range_max": _r(min(scan.range_max, 30.0)),
        "points": thin_points(scan, max_points),
        "overlay": overlay(request),
    }
