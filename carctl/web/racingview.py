"""The racing layer's view for the HUD's scan canvas: the tracked objects (id, box,
velocity) and what the car does about them (cruising, following at which time gap,
passing on which side), rounded and bounded like the rest of the scan feed.

Its own module (and its own ``racing`` key in the overlay, drawn by static/racing.js)
so the HUD's other views stay apart from it.
"""

from __future__ import annotations

import math
from typing import Any

from carctl.pipeline.racing.layer import RacingView

MAX_TRACKS = 8
SIDES = {1: "left", -1: "right", 0: ""}


def _finite(value: float, digits: int = 2) -> float | None:
    return round(float(value), digits) if math.isfinite(value) else None


def racing_overlay(view: RacingView) -> dict[str, Any]:
    """Plain JSON (no NaN or inf: null where a gap is unknown)."""
    tracks = [
        t.as_dict()
        for t in view.tracks[:MAX_TRACKS]
        if all(math.isfinite(v) for v in (t.x, t.y, t.vx, t.vy, t.length, t.width, t.yaw))
    ]
    return {
        "mode": view.mode.value,
        "side": SIDES.get(view.side, ""),
        "leader": view.leader,
        "gap": _finite(view.gap),
        "time_gap": _finite(view.time_gap),
        "set_time_gap": _finite(view.set_time_gap),
        "why": view.why,
        "tracks": tracks,
    }
