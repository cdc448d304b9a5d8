"""Static obstacles: boxes from a JSON file or spread along the lap by ``auto:N[:SEED]``."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from carctl.errors import UsageError
from carctl.messages import FloatArray
from carctl.sim.track import Track

AUTO_LENGTH = 0.5
AUTO_WIDTH = 0.3
AUTO_MIN_GAP = 0.6
KEEP_CLEAR_OF_START = 4.0  # m of track after the start pose left free


@dataclass(frozen=True)
class Box:
    """A box in track coordinates; ``length`` along ``yaw``, ``width`` across it."""

    x: float
    y: float
    length: float
    width: float
    yaw: float = 0.0

    def corners(self) -> FloatArray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hl, hw = self.length / 2, self.width / 2
        local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        rot = np.array([[c, -s], [s, c]])
        out: FloatArray = local @ rot.T + np.array([self.x, self.y])
        return out

    def segments(self) -> FloatArray:
        k = self.corners()
        return np.hstack((k, np.roll(k, -1, axis=0)))


def parse_obstacles(spec: str | None, track: Track) -> list[Box]:
    """``None`` → none; ``auto:N[:SEED]`` → generated; anything else → a JSON file of boxes."""
    if not spec:
        return []
    if spec.startswith("auto:"):
        parts = spec.split(":")
        try:
            n = int(parts[1])
            seed = int(parts[2]) if len(parts) > 2 else 0
        except (IndexError, ValueError):
            raise UsageError("--obstacles", spec, "expected auto:N or auto:N:SEED") from None
        if len(parts) > 3 or not 0 <= n <= 200:
            raise UsageError("--obstacles", spec, "expected auto:N[:SEED] with 0 <= N <= 200")
        return auto_obstacles(track, n, seed)
    path = Path(spec)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise UsageError(spec, "", f"cannot read obstacle file: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise UsageError(spec, "", f"not valid JSON: {exc}") from None
    if not isinstance(data, list):
        raise UsageError(spec, "", "expected a JSON list of boxes")
    boxes = []
    for i, item in enumerate(data):
        if not isinstance(item, dict):
            raise UsageError(spec, f"[{i}]", "expected an object {x, y, length, width, yaw}")
        unknown = set(item) - {"x", "y", "length", "width", "yaw"}
        if unknown:
            raise UsageError(spec, f"[{i}].{sorted(unknown)[0]}", "unknown key")
        try:
            box = Box(
                x=float(item["x"]),
                y=float(item["y"]),
                length=float(item["length"]),
                width=float(item["width"]),
                yaw=float(item.get("yaw", 0.0)),
            )
        except KeyError as exc:
            raise UsageError(spec, f"[{i}].{exc.args[0]}", "missing") from None
        except (TypeError, ValueError):
            raise UsageError(spec, f"[{i}]", "values must be numbers") from None
        values = (box.x, box.y, box.length, box.width, box.yaw)
        if not all(math.isfinite(v) for v in values) or box.length <= 0 or box.width <= 0:
            raise UsageError(spec, f"[{i}]", "length and width must be positive and finite")
        boxes.append(box)
    return boxes


def auto_obstacles(track: Track, n: int, seed: int) -> list[Box]:
    """``n`` boxes of 0.5 x 0.3 m spread along the lap, alternating sides, each against its
    wall side with at least 0.6 m of free track beside it."""
    if n == 0:
        return []
    rng = np.random.default_rng(seed)
    length = track.length
    start_s, _ = track.progress(track.start_pose().x, track.start_pose().y)
    usable = length - KEEP_CLEAR_OF_START - 2.0
    spacing = usable / n
    boxes = []
    tangents = np.gradient(track.centerline, axis=0)
    for k in range(n):
        s = start_s + KEEP_CLEAR_OF_START + spacing * (k + rng.uniform(0.2, 0.8))
        i = round((s % length) / length * len(track.centerline)) % len(track.centerline)
        c = track.centerline[i]
        t = tangents[i] / np.linalg.norm(tangents[i])
        normal = np.array([-t[1], t[0]])
        wl, wr = float(track.width_left[i]), float(track.width_right[i])
        width = wl + wr
        slack = max(0.0, width - AUTO_WIDTH - AUTO_MIN_GAP - 0.1)
        from_wall = 0.05 + rng.uniform(0.0, slack)
        if k % 2 == 0:  # left side
            offset = wl - from_wall - AUTO_WIDTH / 2
        else:
            offset = -(wr - from_wall - AUTO_WIDTH / 2)
        p = c + normal * offset
        yaw = math.atan2(float(t[1]), float(t[0]))
        boxes.append(Box(float(p[0]), float(p[1]), AUTO_LENGTH, AUTO_WIDTH, yaw))
    return boxes
