"""A small oval (about 35 m a lap) for tuning tests: a lap takes seconds, not tens."""

from __future__ import annotations

import json
import math
from pathlib import Path


def _stadium(straight: float, radius: float, n: int = 120) -> list[list[float]]:
    pts: list[list[float]] = []
    half = straight / 2
    for i in range(n):
        a = -math.pi / 2 + math.pi * i / n
        pts.append([half + radius * math.cos(a), radius * math.sin(a)])
    for i in range(n):
        a = math.pi / 2 + math.pi * i / n
        pts.append([-half + radius * math.cos(a), radius * math.sin(a)])
    return pts


def write_oval(path: Path) -> Path:
    """The oval as a wall file (counter-clockwise: the inner wall on the car's left)."""
    data = {
        "name": "oval",
        "centerline": _stadium(8.0, 3.0),
        "inner": _stadium(8.0, 2.2),
        "outer": _stadium(8.0, 3.8),
    }
    path.write_text(json.dumps(data))
    return path
